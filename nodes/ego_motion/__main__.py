import sys

from nodes.ego_motion.node import main

sys.exit(main())
