"""The `vantage` command line."""
