"""telepredict: dashboards package."""
