"""The obstacle-world front end of strategy discovery: the stage cluster_obstacles (``__main__``)."""
