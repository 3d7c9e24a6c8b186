import sys

from nodes.detector_replay.node import main

sys.exit(main())
