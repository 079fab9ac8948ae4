"""brdct-hil campaign: spec validation, expansion, the pure run, the store, pool/Dask/resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from brdct_hil.campaign import execute as execute_mod
from brdct_hil.campaign.execute import classify, execute
from brdct_hil.campaign.spec import expand, load_spec, parse_bound
from brdct_hil.campaign.store import JOURNAL, PARQUET, ResultStore, read_parquet
from brdct_hil.cli import main
from brdct_hil.errors import ConfigError

pyarrow = pytest.importorskip("pyarrow")

SMALL = """
name: small
grid: {controller.shift.t_ps_nm: [16, 18]}
montecarlo:
  n: 2
  seed: 7
  params:
    plant.powertrain.j_ps_kg_m2: {relative_pct: 10}
    mu: {keys: [plant.friction.mu_base, plant.friction.mu_slip_gain], relative_pct: 20}
    plant.sensors.seed: {integers: [1, 1000]}
laws: [proposed]
bounds: ["rms_slip_error_rad_s <= 0.33", "diverged == false"]
"""


def _spec(tmp_path: Path, text: str = SMALL, name: str = "spec.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _metrics_by_id(rows: list[dict]) -> dict[str, dict]:
    skip = {"wall_s", "worker"}
    return {r["run_id"]: {k: v for k, v in r.items() if k not in skip} for r in rows}


# --------------------------------------------------------------------------- spec


@pytest.mark.parametrize(
    "text, needle",
    [
        ("bogus: 1\n", "bogus"),
        ("montecarlo: {n: 2, params: {plant.powertrain.j_ps_kg_m2: {normal: [0.2, -0.1]}}}\n", "std must be >= 0"),
        ("montecarlo: {n: 2, params: {plant.powertrain.j_ps_kg_m2: {relative_pct: -5}}}\n", "[0, 100)"),
        ("montecarlo: {n: 2, params: {plant.powertrain.j_ps_kg_m2: {uniform: [0.3, 0.2]}}}\n", "below low"),
        ("bounds: ['no_such_metric <= 1']\n", "unknown metric 'no_such_metric'"),
        ("bounds: ['rms_slip_error_rad_s ~ 1']\n", "not 'metric OP value'"),
        ("laws: [proposed, telepathy]\n", "unknown law"),
        ("grid: {plant.nosection.x: [1, 2]}\n", "no such section"),
        ("grid: {plant.powertrain.j_ps_kg_m2: [-1.0]}\n", "run 0"),
        ("grid: {speed: [1]}\n", "not a config key"),
        ("montecarlo: {n: 2, params: {plant.powertrain.nokey: {relative_pct: 5}}}\n", "no such key"),
        # expanding validates each run (~3 ms, ~13 kB): 10^6 runs were minutes of silence and 13 GB before the first run
        ("montecarlo: {n: 60000}\nlaws: [proposed, none]\n", "1 grid point(s) x 60,000 sample(s) x 2 law(s) = 120,000 runs, more than 100,000"),
        pytest.param("grid: {controller.shift.t_ps_nm: [" + ", ".join(str(12 + i / 1000) for i in range(400)) + "], "
                     "plant.powertrain.j_ps_kg_m2: [" + ", ".join(str(0.1 + i / 1e5) for i in range(300)) + "]}\n",
                     "= 120,000 runs", id="grid-400x300-points"),
    ],
)
def test_bad_spec_is_one_line_exit_2_before_any_run(tmp_path, capsys, text, needle):
    spec = _spec(tmp_path, text)
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err, err
    assert len(err.splitlines()) == 1
    assert not (out / JOURNAL).exists()


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path, capsys):
    pytest.importorskip("distributed")
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert main(["campaign", str(spec), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot connect" in err[0]
    assert not (out / JOURNAL).exists()


def test_samples_do_not_depend_on_n_or_order(tmp_path):
    few = expand(load_spec(_spec(tmp_path, SMALL)), code="x")
    many = expand(load_spec(_spec(tmp_path, SMALL.replace("n: 2", "n: 5"), "many.yaml")), code="x")
    distinct = {(r.point["controller.shift.t_ps_nm"], r.sample["plant.sensors.seed"]) for r in few}
    assert len(few) == 4 and len(many) == 10
    # sample i of a grid point is the same draw whatever n is
    few_pt = [r.sample for r in few if r.point["controller.shift.t_ps_nm"] == 16]
    many_pt = [r.sample for r in many if r.point["controller.shift.t_ps_nm"] == 16]
    assert few_pt == many_pt[:2]
    assert len(distinct) == 4


def test_relative_group_scales_every_key_by_one_factor(tmp_path):
    runs = expand(load_spec(_spec(tmp_path)), code="x")
    base = load_spec(_spec(tmp_path)).plant["friction"]
    for r in runs:
        f1 = r.plant["friction"]["mu_base"] / base["mu_base"]
        f2 = r.plant["friction"]["mu_slip_gain"] / base["mu_slip_gain"]
        assert f1 == pytest.approx(f2, rel=1e-12)
        assert 0.8 <= f1 <= 1.2
    assert len({r.plant["friction"]["mu_base"] for r in runs}) == 2  # two samples


def test_run_id_depends_on_inputs_and_code(tmp_path):
    a = expand(load_spec(_spec(tmp_path)), code="v1")
    b = expand(load_spec(_spec(tmp_path)), code="v1")
    c = expand(load_spec(_spec(tmp_path)), code="v2")
    assert [r.run_id for r in a] == [r.run_id for r in b]
    assert len({r.run_id for r in a}) == len(a)
    assert not {r.run_id for r in a} & {r.run_id for r in c}


def test_bounds_and_status():
    p = Path("x.yaml")
    from brdct_hil.metrics import METRIC_KEYS

    b = parse_bound(p, "rms_slip_error_rad_s <= 0.15", METRIC_KEYS)
    d = parse_bound(p, "diverged == false", METRIC_KEYS)
    run = {"shift_started": True, "diverged": False}
    assert classify({**run, "rms_slip_error_rad_s": 0.1}, (b, d))[0] == "ok"
    assert classify({**run, "rms_slip_error_rad_s": 0.2}, (b, d))[0] == "missed"
    assert classify({**run, "rms_slip_error_rad_s": None}, (b, d))[0] == "missed"  # cannot verify = fail
    assert classify({**run, "rms_slip_error_rad_s": 0.1, "diverged": True}, (b, d))[0] == "diverged"
    # a run that never shifted is no pass, whatever the bounds (a review: with only diverged == false it was ok)
    status, message, failed = classify({"shift_started": False, "diverged": False, "no_shift_reason": "clutch-1 speed "
                                        "peaked at 299 rpm < 300 rpm shift point"}, (d,))  # fmt: skip
    assert status == "missed" and message == "no shift: clutch-1 speed peaked at 299 rpm < 300 rpm shift point"
    assert failed == ["shift_started"]
    with pytest.raises(ConfigError):
        parse_bound(p, "diverged <= true", METRIC_KEYS)


def test_run_that_raises_is_an_error_row(tmp_path):
    run = expand(load_spec(_spec(tmp_path)), code="x")[0]
    broken = type(run)(**{**run.__dict__, "controller": {**run.controller, "sample_time_s": "fast"}})
    row = execute(broken)
    assert row["status"] == "error" and "sample_time_s" in row["message"]
    assert row["run_id"] == run.run_id


def test_store_survives_a_cut_journal_line(tmp_path):
    store = ResultStore(tmp_path, resume=False)
    store.add({"run_id": "a", "index": 0, "law": "proposed", "status": "ok"})
    store._journal.write('{"run_id": "b", "ind')  # a campaign killed mid-write
    store._journal.close()
    again = ResultStore(tmp_path, resume=True)
    assert again.done_ids() == {"a"} and again.journal_problems == 1
    with pytest.raises(Exception, match="--resume"):
        ResultStore(tmp_path, resume=False)
    # the first row after the cut line starts a line of its own (it was appended to the fragment and lost with it)
    again.add({"run_id": "c", "index": 2, "law": "proposed", "status": "ok"})
    again.close()
    (tmp_path / PARQUET).unlink()  # the journal alone must hold it (a review: the parquet had hidden the loss)
    third = ResultStore(tmp_path, resume=True)
    assert third.done_ids() == {"a", "c"} and third.journal_problems == 1


def test_malformed_journal_rows_are_skipped_and_mixed_types_still_write_parquet(tmp_path):
    store = ResultStore(tmp_path, resume=False)
    store.add({"run_id": "a", "index": 0, "law": "proposed", "status": "ok", "diverged": False})
    for bad in ('"just a string"', "[1, 2]", '{"index": 1}', '{"run_id": "", "index": 1}',
                '{"run_id": "b", "index": "3"}', '{"run_id": "b", "index": true}', '{"run_id": "b", "law": 5}'):
        store._journal.write(bad + "\n")
    store.add({"run_id": "d", "index": 3, "law": "proposed", "status": "ok", "diverged": 1})  # another type, same column
    store.close()  # wrote the parquet (a bool and an int in one column raised ArrowInvalid here)
    again = ResultStore(tmp_path, resume=True)
    assert again.done_ids() == {"a", "d"} and again.journal_problems == 7
    rows = {r["run_id"]: r for r in read_parquet(tmp_path / PARQUET)}
    assert rows["a"]["diverged"] == "false" and rows["d"]["diverged"] == "1"  # kept as JSON text
    again.close()
    # a nested line is one more problem, not a RecursionError
    (tmp_path / JOURNAL).open("a").write('{"run_id": "e", "x": ' + "[" * 100000 + "]" * 100000 + "}\n")
    assert ResultStore(tmp_path, resume=True).journal_problems == 8


def test_a_parquet_rewritten_with_a_float_index_keeps_its_rows(tmp_path):
    """A review: pandas writes an index column with a null as float64; those rows were dropped without a word and the
    parquet rewritten without them."""
    import pyarrow.compute  # noqa: F401
    import pyarrow.parquet as pq

    store = ResultStore(tmp_path, resume=False)
    for i in range(3):
        store.add({"run_id": f"r{i}", "index": i, "law": "proposed", "status": "ok"})
    store.close()
    (tmp_path / JOURNAL).unlink()
    t = pq.read_table(tmp_path / PARQUET)
    pq.write_table(t.set_column(t.schema.get_field_index("index"), "index", t["index"].cast(pyarrow.float64())), tmp_path / PARQUET)
    again = ResultStore(tmp_path, resume=True)
    assert again.done_ids() == {"r0", "r1", "r2"} and all(type(r["index"]) is int for r in again.rows.values())


def test_damaged_store_files_are_one_line_errors(tmp_path, capsys):
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    (out / JOURNAL).mkdir(parents=True)  # a folder where the journal should be
    assert main(["campaign", str(spec), "--out", str(out), "--resume", "--limit", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read the journal" in err[0]
    out2 = tmp_path / "out2"
    (out2 / PARQUET).mkdir(parents=True)  # a folder where runs.parquet should be: said at the end, the rows kept
    assert main(["campaign", str(spec), "--out", str(out2), "--resume", "--limit", "1", "--workers", "1", "--no-plots"]) == 2
    assert "every row is in" in capsys.readouterr().err
    assert len((out2 / JOURNAL).read_text().splitlines()) == 1


def test_a_hand_edited_metric_of_another_type_fails_its_bound_without_a_traceback(tmp_path, capsys):
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--limit", "2", "--workers", "1", "--no-plots"]) == 0
    rows = [json.loads(line) for line in (out / JOURNAL).read_text().splitlines()]
    rows[0]["rms_slip_error_rad_s"] = "abc"
    rows[1]["rms_slip_error_rad_s"] = {"a": 1}
    (out / JOURNAL).write_text("".join(json.dumps(r) + "\n" for r in rows))
    (out / PARQUET).unlink()
    capsys.readouterr()
    assert main(["campaign", str(spec), "--out", str(out), "--resume", "--limit", "0", "--no-plots", "--check"]) == 1
    assert "Traceback" not in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["by_law"]["proposed"]["bounds"]["rms_slip_error_rad_s <= 0.33"]["failed"] == 2


# --------------------------------------------------------------------------- whole campaigns


@pytest.mark.slow
def test_failing_and_dying_runs_are_recorded_and_the_campaign_completes(tmp_path, monkeypatch, capsys):
    real = execute_mod._simulate
    runs = expand(load_spec(_spec(tmp_path)))
    victim, raiser = runs[1].run_id, runs[2].run_id

    def flaky(run):
        if run.run_id == raiser:
            raise RuntimeError("constructed failure")
        if run.run_id == victim:
            os.kill(os.getpid(), signal.SIGKILL)  # the worker process dies under the run
        return real(run)

    monkeypatch.setattr(execute_mod, "_simulate", flaky)  # fork start method: workers inherit it
    out = tmp_path / "out"
    assert main(["campaign", str(_spec(tmp_path)), "--out", str(out), "--workers", "2", "--no-plots"]) == 0
    rows = {r["run_id"]: r for r in read_parquet(out / PARQUET)}
    assert len(rows) == len(runs)
    assert rows[raiser]["status"] == "error" and "constructed failure" in rows[raiser]["message"]
    assert rows[victim]["status"] == "error" and "worker process died" in rows[victim]["message"]
    others = [r for i, r in rows.items() if i not in (victim, raiser)]
    assert others and all(r["status"] == "ok" for r in others)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["errors"] == 2 and summary["runs"] == len(runs)
    assert "constructed failure" in capsys.readouterr().err


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "brdct_hil", "campaign", *args]


def _signal_after_rows(spec: Path, out: Path, env: dict, sig: int, rows: int) -> tuple[int, bytes]:
    """A two-worker campaign subprocess sent ``sig`` once its journal has ``rows`` rows; (exit code, stderr)."""
    proc = subprocess.Popen(_cli(str(spec), "--out", str(out), "--workers", "2", "--no-plots"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        j = out / JOURNAL
        if j.exists() and len(j.read_text().splitlines()) >= rows:
            break
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.mark.slow
def test_sigint_then_resume_equals_an_uninterrupted_campaign(tmp_path):
    text = SMALL.replace("n: 2", "n: 4")
    spec = _spec(tmp_path, text)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    ref = tmp_path / "ref"
    subprocess.run(_cli(str(spec), "--out", str(ref), "--workers", "2", "--no-plots"), check=True, env=env, capture_output=True, timeout=600)
    cut = tmp_path / "cut"
    rc, err = _signal_after_rows(spec, cut, env, signal.SIGINT, 3)
    assert rc == 130, err.decode()
    partial = read_parquet(cut / PARQUET)
    assert 3 <= len(partial) < 8
    r2 = subprocess.run(_cli(str(spec), "--out", str(cut), "--resume", "--no-plots"), env=env, capture_output=True, timeout=600)
    assert r2.returncode == 0, r2.stderr.decode()
    assert _metrics_by_id(read_parquet(cut / PARQUET)) == _metrics_by_id(read_parquet(ref / PARQUET))
    r3 = subprocess.run(_cli(str(spec), "--out", str(cut), "--resume", "--no-plots"), env=env, capture_output=True, timeout=600)
    assert r3.returncode == 0 and b"0 to run" in r3.stderr
    assert json.loads((cut / "summary.json").read_text())["new_runs"] == 0


def test_a_config_init_copy_of_a_shipped_spec_runs_on_the_copied_configs(tmp_path):
    """The shipped specs name their base configs relative to themselves (they said null = the package's configs, so
    a `config init` copy ran on the shipped controller and plant while its scenarios were the copies)."""
    from brdct_hil.config_cli import init_configs

    init_configs(tmp_path / "cfg")
    for name in ("montecarlo", "matrix"):
        spec = load_spec(tmp_path / "cfg" / "campaigns" / f"{name}.yaml")
        assert spec.base_paths == {"controller": tmp_path / "cfg" / "controller.yaml", "plant": tmp_path / "cfg" / "plant.yaml"}
    edited = tmp_path / "cfg" / "controller.yaml"
    edited.write_text(edited.read_text().replace("t_ps_nm: 17.0", "t_ps_nm: 16.5", 1))
    spec = load_spec(tmp_path / "cfg" / "campaigns" / "montecarlo.yaml")
    assert spec.controller["shift"]["t_ps_nm"] == 16.5


def test_a_partial_campaign_says_so_in_summary_report_and_stderr(tmp_path, capsys):
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--limit", "1", "--workers", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 1 and summary["runs_planned"] == 4 and summary["complete"] is False
    assert "**Partial: 1 of 4 runs done**" in (out / "report.md").read_text()
    assert "partial: 1 of 4 runs done" in capsys.readouterr().err
    assert main(["campaign", str(spec), "--out", str(out), "--resume", "--workers", "2", "--no-plots"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == summary["runs_planned"] == 4 and summary["complete"] is True
    assert "partial" not in capsys.readouterr().err


def test_resume_with_another_spec_is_refused_and_an_edited_spec_says_what_it_leaves_out(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["campaign", str(_spec(tmp_path)), "--out", str(out), "--limit", "1", "--workers", "1", "--no-plots"]) == 0
    other = _spec(tmp_path, SMALL.replace("name: small", "name: other"), "other.yaml")
    capsys.readouterr()
    assert main(["campaign", str(other), "--out", str(out), "--resume", "--limit", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds campaign 'small'" in err and len(err.splitlines()) == 1
    edited = _spec(tmp_path, SMALL.replace("[16, 18]", "[15, 19]"), "edited.yaml")  # same name, other grid: no old run
    assert main(["campaign", str(edited), "--out", str(out), "--resume", "--limit", "0", "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "1 row(s) in" in err and "not runs of this spec" in err
    assert json.loads((out / "summary.json").read_text())["runs"] == 0


def test_the_folder_spec_check_never_locks_a_folder_out_and_never_crashes(tmp_path, capsys):
    """A review: an older version's folder (no campaign.json) resumed with a wrong spec got that spec's name written,
    and then its own spec was refused; a deeply nested campaign.json was a RecursionError traceback."""
    out = tmp_path / "out"
    small = _spec(tmp_path)
    assert main(["campaign", str(small), "--out", str(out), "--limit", "1", "--workers", "1", "--no-plots"]) == 0
    (out / "campaign.json").unlink()  # as an older version left it
    other = _spec(tmp_path, SMALL.replace("name: small", "name: other").replace("[16, 18]", "[15, 19]"), "other.yaml")
    assert main(["campaign", str(other), "--out", str(out), "--resume", "--limit", "0", "--no-plots"]) == 0  # unchecked
    assert not (out / "campaign.json").exists()  # its rows are not that spec's: no name written
    assert main(["campaign", str(small), "--out", str(out), "--resume", "--limit", "0", "--no-plots"]) == 0
    assert json.loads((out / "campaign.json").read_text())["name"] == "small"  # every row is this spec's
    for text in ("[" * 100000 + "]" * 100000, "garbage", "null", '{"name": 5}'):
        (out / "campaign.json").write_text(text)
        capsys.readouterr()  # (the folder's own spec: every row is its, so only the damage stops the write)
        assert main(["campaign", str(small), "--out", str(out), "--resume", "--limit", "0", "--no-plots"]) == 0
        assert "Traceback" not in capsys.readouterr().err
        assert (out / "campaign.json").read_text() == text  # never overwritten


@pytest.mark.slow
def test_sigterm_to_one_worker_is_a_dead_worker_not_the_end_of_the_campaign(tmp_path):
    """A review: the workers inherited the parent's SIGTERM handler, so a SIGTERM to one worker stopped the whole
    campaign (exit 130, 5 of 400 rows); a dead worker's runs are re-run and the campaign completes."""
    spec = _spec(tmp_path, SMALL.replace("n: 2", "n: 4"))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    out = tmp_path / "out"
    proc = subprocess.Popen(_cli(str(spec), "--out", str(out), "--workers", "2", "--no-plots"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    workers: list[int] = []
    while time.monotonic() < deadline and not workers:
        j = out / JOURNAL
        if j.exists() and j.read_text().count("\n") >= 1:
            children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
            workers = [int(p) for p in children.read_text().split()] if children.exists() else []
        time.sleep(0.05)
    assert workers, "no worker process found"
    os.kill(workers[0], signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    assert len(read_parquet(out / PARQUET)) == 8
    assert json.loads((out / "summary.json").read_text())["complete"] is True


@pytest.mark.slow
def test_sigterm_keeps_the_rows_and_writes_parquet_and_summary(tmp_path):
    """SIGTERM (kill, a batch system's limit) ended the process at once: the journal alone, no runs.parquet or summary."""
    spec = _spec(tmp_path, SMALL.replace("n: 2", "n: 4"))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    cut = tmp_path / "cut"
    rc, err = _signal_after_rows(spec, cut, env, signal.SIGTERM, 2)
    assert rc == 143, err.decode()
    assert b"terminated (SIGTERM)" in err and b"continue with --resume" in err
    rows = read_parquet(cut / PARQUET)
    summary = json.loads((cut / "summary.json").read_text())
    assert 2 <= len(rows) < 8 and summary["runs"] == len(rows) and summary["runs_planned"] == 8
    assert summary["complete"] is False


@pytest.mark.slow
def test_dask_cluster_gives_the_same_rows_as_the_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = _spec(tmp_path, SMALL.replace("[16, 18]", "[17]"))
    pool = tmp_path / "pool"
    assert main(["campaign", str(spec), "--out", str(pool), "--workers", "2", "--no-plots"]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        dask_out = tmp_path / "dask"
        assert main(["campaign", str(spec), "--out", str(dask_out), "--scheduler", cluster.scheduler_address, "--no-plots"]) == 0
    a, b = read_parquet(pool / PARQUET), read_parquet(dask_out / PARQUET)
    assert len(a) == 2 and _metrics_by_id(a) == _metrics_by_id(b)


@pytest.mark.slow
def test_report_files(tmp_path):
    spec = _spec(tmp_path, SMALL.replace("laws: [proposed]", "laws: [proposed, none]").replace("n: 2", "n: 1"))
    out = tmp_path / "out"
    main(["campaign", str(spec), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    for key in ("runs", "new_runs", "errors", "wall_s"):
        assert key in summary
    for law in ("proposed", "none"):
        s = summary["by_law"][law]
        assert set(s["bounds"]) == {"rms_slip_error_rad_s <= 0.33", "diverged == false"}
        assert {"p5", "p50", "p95", "max"} <= set(s["metrics"]["rms_slip_error_rad_s"])
        assert 0.0 <= s["pass_rate"] <= 1.0
    report = (out / "report.md").read_text()
    for png in ("histograms.png", "heatmap.png"):
        assert (out / png).stat().st_size > 1000 and png in report


def test_scenario_grid_applies_each_scenario_and_its_check_bounds(tmp_path):
    scen = Path(__file__).resolve().parents[1] / "config" / "scenarios"
    text = f"""
name: scen
grid: {{scenario: ["{scen / 'default.yaml'}", "{scen / 'tps_12.yaml'}"]}}
laws: [proposed]
check_bounds: true
"""
    runs = expand(load_spec(_spec(tmp_path, text)), code="x")
    assert [r.scenario for r in runs] == ["default", "tps_12"]
    assert runs[1].controller["shift"]["t_ps_nm"] == 12.0 and runs[0].controller["shift"]["t_ps_nm"] == 17.0
    bounds = [{b.metric for b in r.bounds} for r in runs]
    assert "skill_tv" in bounds[0] and "skill_tv" not in bounds[1]  # tps_12 drops it


def test_bad_scenario_file_in_the_grid_is_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad_scenario.yaml"
    bad.write_text("name: x\nmismatch: {inertia_scale: -1}\n")
    spec = _spec(tmp_path, f"grid: {{scenario: ['{bad}']}}\n")
    assert main(["campaign", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert "inertia_scale" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["../../escaped", "/tmp/abs", "..", ".hidden", "a\\\\b", "x" * 101, "\U0001f600" * 26])
def test_a_spec_name_must_be_a_plain_folder_name(tmp_path: Path, name: str) -> None:
    """A review: the default output folder is out/campaign/NAME, and "../../x" or "/abs" wrote outside it."""
    text = SMALL.replace("name: small", f"name: {json.dumps(name)}")
    with pytest.raises(ConfigError, match=r"name: must be a plain file name"):
        load_spec(_spec(tmp_path, text))
