import sys

from nodes.tracker.node import main

sys.exit(main())
