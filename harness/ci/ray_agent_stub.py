"""What a Ray instance heliturn starts itself runs in place of Ray's two node agents (:data:`harness.ci.ray_pool.RAY_AGENT_STUBS`).

The raylet starts its dashboard agent and runtime-env agent from the commands it is given and exits as soon as
either of them exits (it fate-shares with them); nothing heliturn runs asks them for anything (no metrics, no
dashboard, no runtime env: see :mod:`harness.ci.ray_pool`). This process only stays alive while the raylet that
started it is, then exits: killed with it when the raylet stops (ray.shutdown), or within a second when it dies.
A terminal's Ctrl-C (SIGINT to the whole process group) is left to the driver's clean-up, which stops the raylet.

Run by path with ``python -I -S`` (arguments, the agents' own, are ignored): the interpreter's built-in modules
only, no site-packages, ~10 ms of CPU to start against the agents' ~1.5 s.
"""

import os
import signal
import time


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raylet = os.getppid()
    while raylet != 1 and os.getppid() == raylet:  # re-parented (to init or a subreaper): the raylet is gone
        time.sleep(1.0)


if __name__ == "__main__":
    main()
