"""Starting a child as a terminal's shell does, for the Ctrl-C tests.

A shell without job control (``sh -c '... &'``, ``nohup``, many CI runners) starts its
background commands with SIGINT ignored, and an ignored signal stays ignored across
``fork`` and ``exec``: pytest run that way passes it on to every child, whose Python then
installs no KeyboardInterrupt handler, and a Ctrl-C test would see the signal do nothing.
A terminal's foreground process has the default action, which :func:`like_a_terminal`
restores in the child before it starts.
"""

import signal


def like_a_terminal() -> None:
    """``preexec_fn`` of the Ctrl-C tests' children: SIGINT back to its default action."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
