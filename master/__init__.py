"""telepredict: master package."""
