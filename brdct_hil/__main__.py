import sys

try:
    from brdct_hil.cli import main
except KeyboardInterrupt:  # Ctrl-C while the package imports: one line, like the CLI's own
    print("brdct-hil: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
