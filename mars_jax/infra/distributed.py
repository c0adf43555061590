"""Multi-process runs (``train.py --distributed``, ``eval.py --distributed``): one process per
host, JAX's own coordinator, every process's devices in one mesh.

Where the cluster comes from (``cluster_from_env``): ``JAX_COORDINATOR_ADDRESS``,
``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``, or a SLURM step (``SLURM_NTASKS``,
``SLURM_PROCID``; JAX finds the coordinator from the node list). ``initialize`` must come before
anything starts the XLA backend (importing ``mars_jax`` does not: ``tests/test_distributed.py``);
on CPU the cross-process collectives are gloo's (TCP), on GPUs NCCL's.

A process whose peer dies learns it from the failed collective (gloo: connection reset, at
once) or from the coordinator's missed heartbeats; JAX's runtime then aborts the process from
C++ with a page of log. ``supervise`` runs the real work in a child process and turns that into
one line and ``EXIT_PEER_LOST``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Mapping

from mars_jax.infra.cli import EXIT_USAGE, UsageError

EXIT_PEER_LOST = 4  # a multi-process run lost a process (or its coordinator): --resume in every one
WORKER_ENV = "MARS_JAX_DISTRIBUTED_WORKER"  # in the supervised child: the fd to say "joined" on
DEFAULT_TIMEOUT = 120  # seconds to wait for every process at start, and for a silent peer's heartbeat


@dataclasses.dataclass(frozen=True)
class Cluster:
    """Who this process is: ``coordinator`` is ``host:port`` (None: JAX detects it, SLURM)."""

    coordinator: str | None
    num_processes: int
    process_id: int
    source: str  # "JAX_* variables" or "SLURM"


def _int(environ: Mapping[str, str], name: str) -> int:
    try:
        return int(environ[name])
    except ValueError:
        raise UsageError(f"--distributed: {name} must be an integer, got {environ[name]!r}") from None


def cluster_from_env(environ: Mapping[str, str] | None = None) -> Cluster:
    """The cluster this process belongs to, checked; ``UsageError`` naming what is wrong."""
    environ = os.environ if environ is None else environ
    names = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
    if any(n in environ for n in names):
        missing = [n for n in names if n not in environ]
        if missing:
            raise UsageError(f"--distributed: {', '.join(missing)} not set (needs all of {', '.join(names)})")
        address = environ["JAX_COORDINATOR_ADDRESS"]
        if not re.fullmatch(r"\[?[\w.:-]+\]?:\d{1,5}", address):
            raise UsageError(f"--distributed: JAX_COORDINATOR_ADDRESS must be host:port, got {address!r}")
        cluster = Cluster(address, _int(environ, names[1]), _int(environ, names[2]), "JAX_* variables")
    elif "SLURM_NTASKS" in environ and "SLURM_PROCID" in environ:
        cluster = Cluster(None, _int(environ, "SLURM_NTASKS"), _int(environ, "SLURM_PROCID"), "SLURM")
    else:
        raise UsageError(
            "--distributed needs JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID, "
            "or a SLURM step (srun)"
        )
    if cluster.num_processes < 1:
        raise UsageError(f"--distributed: the process count must be at least 1, got {cluster.num_processes}")
    if not 0 <= cluster.process_id < cluster.num_processes:
        raise UsageError(
            f"--distributed: process id {cluster.process_id} is out of range for "
            f"{cluster.num_processes} processes (0 to {cluster.num_processes - 1}; {cluster.source})"
        )
    return cluster


def initialize(cluster: Cluster, timeout: int = DEFAULT_TIMEOUT) -> None:
    """``jax.distributed.initialize`` for ``cluster`` (gloo collectives on CPU), waiting at most
    ``timeout`` seconds for every process; ``UsageError`` when the coordinator cannot be reached
    or the backend was started before."""
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise UsageError("--distributed: the JAX backend was started before jax.distributed.initialize")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU only; GPUs use NCCL
    try:
        jax.distributed.initialize(
            coordinator_address=cluster.coordinator,
            num_processes=cluster.num_processes,
            process_id=cluster.process_id,
            initialization_timeout=timeout,
            heartbeat_timeout_seconds=timeout,
            # at exit every process waits for the others (process 0 may still be writing figures);
            # a dead peer still ends the wait after the heartbeat timeout
            shutdown_timeout_seconds=3600,
        )
    except Exception as e:  # a timeout or a refused connection: the runtime's status text
        where = cluster.coordinator or "the SLURM coordinator"
        raise UsageError(
            f"--distributed: process {cluster.process_id} of {cluster.num_processes} could not join "
            f"the coordinator at {where} within {timeout} s ({first_line(e)})"
        ) from None


def add_arguments(parser, what: str) -> None:
    """``--distributed`` and ``--distributed-timeout`` of ``train.py`` and ``eval.py``."""
    parser.add_argument(
        "--distributed",
        action="store_true",
        help=f"one process of a multi-process run ({what}; the cluster from JAX_COORDINATOR_ADDRESS, "
        "JAX_NUM_PROCESSES and JAX_PROCESS_ID, or SLURM): docs/scale-out.md",
    )
    parser.add_argument(
        "--distributed-timeout",
        type=int,
        default=DEFAULT_TIMEOUT,
        metavar="S",
        help=f"seconds to wait for every process at start and for a silent one (default {DEFAULT_TIMEOUT})",
    )


def start(prog: str, script: str, argv: list[str], args) -> tuple[Cluster | None, int | None]:
    """Join the cluster when ``args.distributed``, before anything starts the JAX backend.

    Returns ``(cluster, None)`` to go on in this process (``cluster`` None without
    ``--distributed``), or ``(cluster, exit code)`` when this process only supervised the one
    that did the work (``supervise``). ``UsageError`` for bad settings, before anything is
    written."""
    if not args.distributed:
        return None, None
    if args.distributed_timeout < 1:
        raise UsageError(f"--distributed-timeout must be at least 1 s, got {args.distributed_timeout}")
    cluster = cluster_from_env()
    if not is_worker():
        return cluster, supervise(prog, [script, *argv], cluster, args.distributed_timeout)
    initialize(cluster, args.distributed_timeout)
    _tell_supervisor_joined()
    return cluster, None


def is_worker() -> bool:
    """Whether this process is a supervised child (``supervise``) that does the work."""
    return WORKER_ENV in os.environ


def _tell_supervisor_joined() -> None:
    fd = os.environ.get(WORKER_ENV, "")
    if fd.isdigit():
        try:
            os.write(int(fd), b"1")
            os.close(int(fd))
        except OSError:
            pass


def process_count() -> int:
    import jax

    return jax.process_count()


def barrier(name: str) -> None:
    """Wait until every process got here (nothing in one process)."""
    if process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def any_process(flag: bool) -> bool:
    """``flag`` or'ed over the processes (a Ctrl-C in one stops all after the same chunk)."""
    if process_count() == 1:
        return bool(flag)
    import numpy as np
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray([flag], np.int32))))


def local_copy(tree):
    """``tree`` as host NumPy arrays when it spans several processes (replicated leaves: every
    process holds the whole value), so that code which runs on one process's devices can take
    it; unchanged in one process."""
    if process_count() == 1:
        return tree
    import jax

    return jax.device_get(tree)


def finish(code: int, cluster: Cluster | None) -> int:
    """The exit of a process of a multi-process run: after a failure it leaves at once
    (``os._exit``: JAX's shutdown would wait for peers that may be gone); 0 returns normally and
    shuts the runtime down with the others."""
    if cluster is None or code == 0:
        return code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


_PEER_FAILURE = re.compile(r"gloo|connection|socket|coordinat|heartbeat|unavailable|deadline|barrier", re.I)


def is_peer_failure(error: BaseException) -> bool:
    """Whether a runtime error says a peer or the coordinator went away (not a bug of ours)."""
    return bool(_PEER_FAILURE.search(str(error)))


def first_line(error: BaseException | str) -> str:
    text = str(error).strip()
    return text.splitlines()[0][:200] if text else type(error).__name__


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0; always true in one process)."""
    import jax

    return jax.process_index() == 0


def peer_lost(prog: str, cluster: Cluster | None, detail: str) -> int:
    """The one line of a lost peer; returns ``EXIT_PEER_LOST``."""
    who = f"process {cluster.process_id} of {cluster.num_processes}" if cluster else "this process"
    print(
        f"{prog}: error: {who} lost the run: another process died or the coordinator is gone "
        f"({detail}); restart every process with --resume",
        file=sys.stderr,
        flush=True,
    )
    return EXIT_PEER_LOST


_RUNTIME_LOG = re.compile(r"^[IWEF]\d{4} \d\d:\d\d:\d\d")  # absl's log prefix (the C++ runtime)


def supervise(prog: str, argv: list[str], cluster: Cluster, timeout: int = DEFAULT_TIMEOUT) -> int:
    """Run ``python argv`` (the same script) as a child that does the work, and return its exit
    code.

    The child's stdout passes through, and so does its stderr until the C++ runtime logs an
    error or warns about the coordination service (a peer died, or the coordinator cannot be
    reached); from then on the runtime's lines are held back (the CLI's own ``prog: ...``
    lines still pass). The child tells the supervisor through a pipe (fd in ``WORKER_ENV``)
    when it joined the cluster. If it then dies of a signal (the runtime aborts it when a peer
    is lost) the supervisor prints one line and returns ``EXIT_PEER_LOST``; if it dies before
    it joined, the coordinator could not be reached: one line, ``EXIT_USAGE``. The child dies
    with the supervisor (``PR_SET_PDEATHSIG`` on Linux), and Ctrl-C reaches both (the same
    process group)."""
    joined_r, joined_w = os.pipe()
    child = subprocess.Popen(
        [sys.executable, *argv],
        env={**os.environ, WORKER_ENV: str(joined_w)},
        stderr=subprocess.PIPE,
        pass_fds=(joined_w,),
        preexec_fn=_die_with_parent,
    )
    os.close(joined_w)
    held: list[str] = []
    joined: list[bool] = []

    def route(line: str) -> None:
        if not held and _RUNTIME_LOG.match(line) and (line[0] in "EF" or "coordination" in line.lower()):
            held.append(line)  # an error or a lost peer's warning: from here on, the runtime's are held
        elif held and not line.startswith(f"{prog}: "):
            held.append(line)
        else:
            sys.stderr.write(line)
            sys.stderr.flush()

    def pump():  # as the bytes come: a progress bar's "\r" updates end in no newline
        fd, rest = child.stderr.fileno(), ""
        while chunk := os.read(fd, 65536):
            pieces = (rest + chunk.decode(errors="replace")).splitlines(keepends=True)
            rest = "" if pieces[-1].endswith("\n") else pieces.pop()
            for line in pieces:
                route(line)
            if rest and not re.match(r"^[IWEF]\d|^" + re.escape(prog), rest):  # not a log line's start
                route(rest)
                rest = ""
        if rest:
            route(rest)

    def wait_joined():
        if os.read(joined_r, 1):
            joined.append(True)
        os.close(joined_r)

    threads = [threading.Thread(target=f, daemon=True) for f in (pump, wait_joined)]
    for t in threads:
        t.start()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # the child handles Ctrl-C (same group)
    try:
        code = child.wait()
    finally:
        signal.signal(signal.SIGINT, old)
    for t in threads:
        t.join(timeout=5)
    status = re.search(r"\b(DEADLINE_EXCEEDED|UNAVAILABLE|INTERNAL|ABORTED)\b:?[^\[\n]*", "".join(held))
    detail = first_line(status.group(0)) if status else f"killed by signal {-code}"
    if code < 0 and not joined:
        where = cluster.coordinator or "the SLURM coordinator"
        print(
            f"{prog}: error: --distributed: process {cluster.process_id} of {cluster.num_processes} "
            f"could not join the coordinator at {where} within {timeout} s ({detail})",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_USAGE
    if code < 0:
        return peer_lost(prog, cluster, detail)
    if code != EXIT_PEER_LOST:  # (that one printed its own line) a traceback, say: show it
        sys.stderr.writelines(ln for ln in held if not _RUNTIME_LOG.match(ln) and not ln.startswith("    @"))
    return code


def _die_with_parent() -> None:
    """In the child, before exec: get SIGKILL when the supervisor dies (Linux; else nothing)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
