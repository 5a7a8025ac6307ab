"""``python -m offroad_env.collect``: the dataset collector's CLI."""
import sys

from .collector import main

sys.exit(main())
