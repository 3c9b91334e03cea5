"""The OpenEMMA inspector: a viser app over `openemma` (panels and scene layers, no model code)."""
