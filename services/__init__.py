"""odos services: one OS process each (python -m services.<name>); the library is odos/."""
