"""The ``zentrack`` command line."""
