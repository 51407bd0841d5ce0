"""odos services: dead-reckoning localisation for differential-drive robots over Zenoh."""

__version__ = "0.1.0"
