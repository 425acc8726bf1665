"""Drake LeafSystems, one per file, thin wrappers around :mod:`bimanual.core`."""
