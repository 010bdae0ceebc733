"""Feature matching stages: ``fpfh_matching`` (FPFH descriptors + multi-instance matching)."""
