"""Datasets: generating samples from the simulator (``generate``), storing and loading them
(``store``)."""
