import sys

from .cli import exit_now, main

if __name__ == "__main__":
    multirun = any(arg in ("-m", "--multirun") for arg in sys.argv[1:])
    main()
    # Every output and cache entry is on disk (atomic writes) and exit_now flushes the logs and
    # streams; the interpreter's teardown of torch, open3d, mujoco and matplotlib (seconds) would
    # only delay the shell's prompt. Not after a sweep: the joblib launcher's worker processes are
    # shut down by that teardown and would be left behind. Errors leave through SystemExit and
    # never get here.
    if not multirun:
        exit_now(0)
