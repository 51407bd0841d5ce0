"""router: a Zenoh router as a Python session in router mode (odos router)."""
