"""``python -m carbc.bench [--quick] [--rounds N] [--out FILE] [overrides ...]`` (``make bench``)."""

from carbc.bench.run import main

if __name__ == "__main__":
    main()
