import sys

from cvr.cli import main

sys.exit(main())
