"""world_sim: owns the true robot states; in-process team simulator and (later) the process."""
