"""``python -m cts_ros.demo``: the same as ``cts_demo``."""
import sys

from .main import main

sys.exit(main())
