"""telepredict: slave package."""
