"""The command lines: `openemma-eval` (eval) and `openemma-record` (record)."""
