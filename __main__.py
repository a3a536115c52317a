import sys

from esc_testbed.cli import main

sys.exit(main())
