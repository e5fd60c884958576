"""The LeafSystems that carry the method (DESIGN.md), one module each."""
