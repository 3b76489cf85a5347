"""Shared pytest set-up: the service fixtures (a real uvicorn server per test) for every service test file."""

pytest_plugins = ["tests.service_fixtures"]
