"""OpenEMMA: end-to-end driving with multimodal LLMs (library; no UI code)."""

__version__ = "0.1.0"
