"""Video jobs: the queue interface, its SQLite implementation, the worker pool."""
