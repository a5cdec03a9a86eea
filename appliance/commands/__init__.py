"""One module per subcommand of ``carrier-appliance`` (see appliance/cli.py)."""
