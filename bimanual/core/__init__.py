"""Pure numpy/scipy/networkx core: no Drake Systems, unit-testable alone."""
