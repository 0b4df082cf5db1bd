"""The test suite, a package so that its modules and tests/helpers import by full name (`tests.helpers.tiny`)."""
