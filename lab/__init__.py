"""qlab robot lab: robots, terrains, simulation, reward databases and the off-line simulator."""

__version__ = "0.1.0"
