"""Gymnasium environments (registration happens here)."""
