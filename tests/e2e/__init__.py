"""End-to-end tests: the service over real HTTP with real worker subprocesses."""
