"""Plots of a shift like the paper's Fig. 10/11 and the Fig. 12 sensitivity (matplotlib, Agg)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_shift(trace: Mapping[str, Sequence[float]], path: str | Path, title: str = "") -> Path:
    """3x3 panels: speeds, clutch torques, actuator forces, d vs d_hat, T_v vs T_v_hat,
    slip and T_d with their references, friction coefficient, phases."""
    plt = _plt()
    d = {k: np.asarray(v, dtype=float) for k, v in trace.items()}
    t = d["t_s"]
    fig, ax = plt.subplots(3, 3, figsize=(15, 10), sharex=True)
    a = ax[0, 0]
    a.plot(t, d["w_ps_rad_s"] * RPM_PER_RAD_S, label="w_ps")
    a.plot(t, d["w_c1_rad_s"] * RPM_PER_RAD_S, label="w_c1")
    a.plot(t, d["w_c2_rad_s"] * RPM_PER_RAD_S, label="w_c2")
    a.set_ylabel("speed [rpm]")
    a.set_title("(a) speeds")
    a = ax[0, 1]
    a.plot(t, d["t_ps_nm"], label="T_ps")
    a.plot(t, d["t_c1_nm"], label="T_c1")
    a.plot(t, d["t_c2_nm"], label="T_c2")
    a.plot(t, d["t_c2_req_nm"], "--", label="T_c2 request")
    a.set_ylabel("torque [N m]")
    a.set_title("(b) source and clutch torques")
    a = ax[0, 2]
    a.plot(t, d["force1_n"], label="F_a1")
    a.plot(t, d["force2_n"], label="F_a2")
    a.plot(t, d["force2_cmd_n"], "--", lw=0.8, label="F_a2 cmd")
    a.set_ylabel("force [N]")
    a.set_title("(c) actuator forces")
    a = ax[1, 0]
    a.plot(t, d["d_n"], label="d (eq. 16, truth)")
    a.plot(t, d["d_hat_n"], label="d_hat")
    a.plot(t, d["d_sensor_friction_n"], ":", label="sensor friction part")
    a.set_ylabel("d [N]")
    a.set_title("(d) actuator uncertainty")
    a = ax[1, 1]
    a.plot(t, d["t_v_nm"], label="T_v (truth)")
    a.plot(t, d["t_v_hat_nm"], label="T_v_hat")
    a.set_ylabel("T_v [N m]")
    a.set_title("(e) road load torque")
    a = ax[1, 2]
    a.plot(t, d["mu2"], label="mu_2 (truth)")
    a.plot(t, d["mu_hat"], label="mu_hat (eq. 14)")
    a.set_ylabel("mu [-]")
    a.set_title("(f) clutch 2 friction coefficient")
    a = ax[2, 0]
    a.plot(t, d["slip_rad_s"], label="slip")
    a.plot(t, d["slip_ref_rad_s"], "--", label="reference")
    a.set_ylabel("slip [rad/s]")
    a.set_title("(g) slip speed")
    a = ax[2, 1]
    a.plot(t, d["t_d_nm"], label="T_d")
    a.plot(t, d["t_d_ref_nm"], "--", label="reference")
    a.set_ylabel("T_d [N m]")
    a.set_title("(h) drive torque")
    a = ax[2, 2]
    a.plot(t, d["phase"], drawstyle="steps-post")
    a.set_yticks(range(6), ["1st", "TP", "IP", "lock", "2nd", "abort"])
    a.set_title("(i) shift phase")
    for row in ax:
        for a in row:
            a.grid(True, alpha=0.3)
            if a.get_legend_handles_labels()[0]:
                a.legend(fontsize=7, loc="best")
    for a in ax[2]:
        a.set_xlabel("time [s]")
    if title:
        fig.suptitle(title, parse_math=False)  # a scenario name is text ("$a^^b$" crashed matplotlib's mathtext)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def plot_sensitivity(w: np.ndarray, mags: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """Fig. 12 style: ``|e_i / D_j|`` in dB over frequency for each law."""
    plt = _plt()
    fig, ax = plt.subplots(1, 1, figsize=(8, 5))
    names = (("e_slip", "T_v"), ("e_slip", "d"), ("e_Td", "T_v"), ("e_Td", "d"))
    colors = ("C0", "C1", "C2", "C3")
    for n, (law, m) in enumerate(mags.items()):
        style = ("-", "--", ":")[n % 3]
        for (i, j), (en, dn), col in zip(((0, 0), (0, 1), (1, 0), (1, 1)), names, colors):
            ax.semilogx(w, 20 * np.log10(np.maximum(m[i, j], 1e-12)), style, color=col, label=f"{en}/{dn} ({law})")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylim(-120.0, 20.0)
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("magnitude [dB]")
    ax.set_title("sensitivity of the tracking errors to the disturbances (cf. paper Fig. 12)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
