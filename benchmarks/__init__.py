"""Speed measurements of the twin (``make bench`` or ``python -m benchmarks [--json]``), not timed tests."""
