"""carrier-appliance: pose of a roughly placed load carrier for an AGV's PLC."""

__version__ = "0.3.0"
