"""Vantage: active perception for drones. This package is the application shell
on top of the others: the ``vantage`` CLI, the demo, the flown evaluation, the
benches and the onboard daemon. Nothing below it imports it (.importlinter)."""

__version__ = "0.1.0"
