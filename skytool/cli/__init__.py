"""The ``skytool`` command line (click). Commands parse options and call library functions."""
