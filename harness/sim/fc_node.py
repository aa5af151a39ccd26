"""The flight-control node in its own process, in parallel with the simulator (pipelined lockstep).

In the default loop (:func:`harness.sim.loop.fly`) both MAVLink nodes take turns in
one process: the answer to tick ``k`` is applied over step ``k`` itself, so
the whole chain sensors -> filter -> controller -> JSBSim is serial. With
``fc_process=True`` the flight-control node runs in a child process and the
two nodes work at the same time: while the FC filters tick ``k`` and computes
its answer, the sim advances JSBSim over step ``k`` with the answer to tick
``k - 1``. Each command therefore takes effect one control period after the
sensor sample it answers (20 ms at 50 Hz) -- the one-sample computational
delay of a digital controller that outputs at the next sample instant. The
run is exactly the one-process loop with an actuator latency of one step
(tested bit for bit), still lockstep and deterministic: the sim never
advances past step ``k + 1`` before the answer to tick ``k`` has arrived.

The child is forked after the air start, so it holds copies of the FC's
parts (filter, controller, its MAVLink end) built in the parent; it needs
``os.fork`` (Linux; tested there only). Both ends poll their socket for
:data:`SPIN_S` before they sleep (see ``mavlink_link._Endpoint``; not on a
single CPU, where the mode gains nothing anyway), and each
watches the other through a pipe: the child's records come back over it when
it ends, for whatever reason, and a child that stops early (its filter
diverged) makes the sim end at once instead of after the watchdog.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import signal
from typing import TYPE_CHECKING, Any

from .mavlink_link import PeerStopped, SimLink
from .procs import die_with_parent
from .types import ExitStatus, LinkTimeout, SimulationDiverged

if TYPE_CHECKING:
    from .loop import FcNode

SPIN_S = 0.002  # longer than one side ever waits for the other in a healthy run (~0.1-0.3 ms)


def spin_s() -> float:
    """How long each end polls before it sleeps: :data:`SPIN_S`, or 0 with a single usable CPU (where a
    spinning end would only keep its peer off the core)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return SPIN_S if cpus >= 2 else 0.0


def _child_main(conn: Any, parent_conn: Any, parent_pid: int, node: FcNode, n_steps: int, spin: float) -> None:
    """Run ``node.step(k)`` for every tick, then send ``node.payload(...)`` to the parent."""
    status = message = error = None
    die_with_parent(parent_pid)  # a SIGKILLed parent runs no cleanup: the kernel ends this process
    parent_conn.close()  # the fork copied the parent's end: without this the child never sees it close
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it stops the child
    node.link.spin_s = spin
    node.link.abort_fds = (conn,)
    gc.disable()  # as in the parent's loop
    try:
        for k in range(n_steps):
            node.step(k)
    except PeerStopped:
        pass  # the sim ended the run; it knows why
    except SimulationDiverged as exc:  # EstimatorDiverged
        status, message = exc.status.value, str(exc)
    except LinkTimeout as exc:
        status, message = ExitStatus.LINK_LOST.value, str(exc)
    except BaseException as exc:  # a bug: the parent re-raises it with this text
        error = f"{type(exc).__name__}: {exc}"
    try:
        conn.send(node.payload(status, message, error))
    finally:
        conn.close()


class FcProcess:
    """Handle on the forked flight-control node. ``start`` -> the sim's loop -> ``finish``."""

    def __init__(self, node: FcNode, n_steps: int, watchdog_s: float) -> None:
        if "fork" not in multiprocessing.get_all_start_methods():
            raise ValueError("fc_process: the flight-control process needs os.fork (not available on this platform)")
        if multiprocessing.current_process().daemon:
            raise ValueError("fc_process: cannot start the flight-control process from a daemonic worker process "
                             "(e.g. a multiprocessing.Pool worker)")
        self.spin_s = spin_s()
        self.node, self.n_steps, self.watchdog_s = node, n_steps, watchdog_s
        ctx = multiprocessing.get_context("fork")
        self._conn, child_conn = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_child_main,
                                 args=(child_conn, self._conn, os.getpid(), node, n_steps, self.spin_s),
                                 name="heliturn-fc", daemon=True)
        self._child_conn = child_conn

    def start(self, sim_link: SimLink) -> None:
        """Fork the child; set ``sim_link`` up for the pipelined loop: two ticks outstanding (tick k goes out
        before the answer to tick k - 1 is read), polling, and watching the child while it waits."""
        self._proc.start()
        self._child_conn.close()  # the parent keeps only its own end
        sim_link.max_outstanding = 2
        sim_link.spin_s = self.spin_s
        sim_link.abort_fds = (self._conn,)

    def kill(self) -> None:
        """End the child now, without its records (the parent's loop is being torn down)."""
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()

    def finish(self) -> tuple[str | None, str | None]:
        """Stop the child if it still runs, take over its records; (status, message) it ended with.

        Raises RuntimeError if the child failed on a bug. A child that died
        without reporting, or does not report within the watchdog, gives
        ``link_lost`` (and is killed); its records are lost, the sim's are
        kept (``node.pad`` fills the FC's columns with NaN).
        """
        try:
            self._conn.send("stop")
        except OSError:
            pass  # it has already exited
        payload = None
        try:
            if self._conn.poll(self.watchdog_s + 1.0):
                payload = self._conn.recv()
        except (EOFError, OSError):
            payload = None
        finally:
            self._conn.close()
            self._proc.join(timeout=self.watchdog_s)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
        if payload is None:
            self.node.pad(self.n_steps)
            return ExitStatus.LINK_LOST.value, (f"flight-control process ended without reporting "
                                                f"(exit code {self._proc.exitcode})")
        if payload.get("error"):
            raise RuntimeError(f"flight-control process failed: {payload['error']}")
        self.node.absorb(payload)
        return payload.get("status"), payload.get("message")
