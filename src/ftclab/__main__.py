import sys

from ftclab.cli import main

sys.exit(main())
