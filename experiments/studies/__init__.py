"""One-off studies behind the defaults: `python -m experiments.studies.NAME`."""
