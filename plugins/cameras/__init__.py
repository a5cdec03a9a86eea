"""In-tree plugins; see appliance/registry.py."""
