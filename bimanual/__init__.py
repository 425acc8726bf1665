"""bimanual: stable two-arm manipulation under changing external forces, on Drake.

Naming rule: PascalCase for the Drake-facing API (Systems, ``Make*``/``Add*`` builders,
``Calc*`` callbacks), snake_case for the numpy core in :mod:`bimanual.core`.
"""

__version__ = "0.1.0"
