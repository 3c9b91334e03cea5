"""Batch evaluation: which samples, the run records, results files, Table 1, and comparing runs."""
