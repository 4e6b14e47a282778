"""Reports: scoring protocols, plots, videos, comparison tables, sweep helpers."""
