"""The thesis's nominal laws (baselines and backup laws of the configs) and the verify adversaries."""
