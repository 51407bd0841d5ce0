"""container: several services' components in one process, handing messages over in-process."""
