"""rosbag2 (MCAP) logs of runs, and recorded robot logs replayed through a controller."""
