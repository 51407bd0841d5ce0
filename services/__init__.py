"""odos services: one OS process each (python -m services.<name>); the library is odos/."""

import odos  # noqa: F401 (its process defaults must be set before any service imports numpy)
