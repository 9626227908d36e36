"""riskcvar: learning risk-aware (VaR / CVaR) traversability costmaps from LiDAR point clouds."""

__version__ = "0.1.0"
