from .cli import exit_now, main

if __name__ == "__main__":
    main()
    # Every output and cache entry is on disk (atomic writes) and exit_now flushes the logs and
    # streams; the interpreter's teardown of torch, open3d, mujoco and matplotlib (seconds) would
    # only delay the shell's prompt. Errors leave through SystemExit and never get here.
    exit_now(0)
