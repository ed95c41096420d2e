import sys

from sitl.tello.server import main

sys.exit(main())
