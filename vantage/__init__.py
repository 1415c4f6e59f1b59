"""Vantage: active perception for drones (application shell and shared helpers)."""

__version__ = "0.1.0"
