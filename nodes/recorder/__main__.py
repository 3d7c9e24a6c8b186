import sys

from nodes.recorder.node import main

sys.exit(main())
