"""The plant service: the simulated R-R-P arm (Exudyn model in :mod:`services.plant.model`)."""
