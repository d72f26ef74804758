"""telepredict: netem package."""
