"""``bench``: a thin command line over the library, one module per subcommand.

Each module adds its parser and a handler that builds a validated config and calls the
library.  Bad input raises a :class:`harness.core.errors.BenchError`, printed here as one
``bench: error:`` line with exit status 2; any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from harness.cli import evaluate, plugins, reports, run, submission, sweep, zoo

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse with bench's error shape: one ``bench: error:`` line and exit status 2 (no usage dump)."""

    def error(self, message: str):
        print(f"bench: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="bench",
        description="Benchmark behavior-targeted attacks and defenses on deep RL agents under one fixed protocol.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    plugins.add_parser(sub)
    run.add_parser(sub)
    sweep.add_parser(sub)
    evaluate.add_parser(sub)
    reports.add_parsers(sub)
    zoo.add_parser(sub)
    submission.add_parser(sub)
    return p


class _StderrHandler(logging.Handler):
    """Writes to whatever ``sys.stderr`` is now (not the stream at set-up time)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), file=sys.stderr)


def _log_to_stderr() -> None:
    log = logging.getLogger("harness")
    if not any(isinstance(h, _StderrHandler) for h in log.handlers):
        log.addHandler(_StderrHandler())
        log.setLevel(logging.INFO)
        log.propagate = False


def main(argv: list[str] | None = None) -> int:
    try:
        args = parser().parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad option (2, its one line already written)
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    _log_to_stderr()
    import harness  # noqa: F401  (registers our plugins)
    from harness.core.errors import BenchError
    from harness.core.registry import load_external_plugins
    from harness.core.signals import Terminated, stop_on_sigterm

    try:
        from harness.core.progress import check_environment

        check_environment()
        from harness.cli.config import plugin_limits

        with stop_on_sigterm(), plugin_limits(args):
            if args.handler in (run.main, sweep.main) and not args.dry_run:
                from harness.pipeline.run import likely_local
                from harness.pipeline.backends.local import start_local_pool_server

                if likely_local(args.executor, args.workers, args.budget):
                    start_local_pool_server()  # its imports overlap the plugins' below
            load_external_plugins()
            return args.handler(args)
    except BenchError as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (Terminated)
        stopped = "terminated" if isinstance(e, Terminated) else "interrupted"
        print(
            f"bench: {stopped}; finished jobs are cached and an unfinished training keeps its last snapshot: "
            "re-run the command to resume",
            file=sys.stderr,
        )
        return e.exit_code if isinstance(e, Terminated) else 130
    except BrokenPipeError:  # `bench list | head`: the reader has gone; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush does not fail too
        return 141  # 128 + SIGPIPE, what a shell reports for a command killed by a closed pipe
    except OSError as e:  # a path that cannot be read or written (into /proc, a file for a folder, ...)
        where = f" {e.filename}" if e.filename else ""
        print(f"bench: error: cannot use{where}: {e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE


def entry() -> None:
    """The ``bench`` program: :func:`main`, then exit without tearing the interpreter down.

    Once torch and the simulators are loaded, Python's own shutdown (freeing every module and
    object one by one) took about a second after the last line was printed (0.85 s of CPU
    after ``bench run`` returned, strace; 0.45 s for ``import torch`` alone), which every
    ``bench`` command paid at its end.  The exit handlers still run (pooled env workers closed,
    Ray shut down, logs flushed) and the streams are flushed; only the freeing is skipped, which
    the operating system does at once.  Where a thread other than the main one is still running,
    or a profiler or debugger is attached (``python -m cProfile -m harness.cli``), the
    interpreter's normal exit runs instead."""
    import atexit
    import threading

    code = main()
    if (
        sys.getprofile() is not None
        or sys.gettrace() is not None
        or any(t is not threading.main_thread() and not t.daemon and t.is_alive() for t in threading.enumerate())
    ):
        sys.exit(code)  # a profiler or debugger writes its findings after this returns
    atexit._run_exitfuncs()  # what the interpreter would run first on exit
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can reach it
            pass
    os._exit(0 if code is None else code)


if __name__ == "__main__":
    sys.exit(main())
