"""``python -m brdct_hil`` and the ``brdct-hil`` console script: :func:`entry`."""

import sys


def entry() -> int:
    """Run the CLI; Ctrl-C while its modules import is one line and exit 130 (no traceback)."""
    try:
        from brdct_hil.cli import main
    except KeyboardInterrupt:
        print("brdct-hil: interrupted", file=sys.stderr)
        return 130
    return main()


if __name__ == "__main__":
    sys.exit(entry())
