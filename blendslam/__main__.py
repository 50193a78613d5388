import sys

from blendslam.cli import main

sys.exit(main())
