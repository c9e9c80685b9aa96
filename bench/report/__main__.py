"""python -m bench.report: the same as endovo-report."""

from bench.commands.report import main

if __name__ == "__main__":
    main()
