"""The simulator: six environment families of worlds, a Spot-like robot exploring them with a
VLP-16 and depth cameras, and odometry with drift. It produces only what a robot log holds
(scans, timestamps, believed poses) plus the truth that only a simulator knows."""
