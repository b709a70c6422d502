"""``python -m hydrojax.bench``: :func:`hydrojax.bench.throughput.main`."""
from .throughput import main

raise SystemExit(main())
