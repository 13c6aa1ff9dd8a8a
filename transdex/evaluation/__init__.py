"""Evaluation of the TransDex networks: point-cloud metrics and the reconstruction report."""
