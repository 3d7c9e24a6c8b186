import sys

from nodes.evaluator.node import main

sys.exit(main())
