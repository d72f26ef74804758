"""telepredict: predict package."""
