"""The plant service: the simulated R-R-P arm (Exudyn model in :mod:`marble.services.plant.model`)."""
