import sys

from vlmfit.cli import main

sys.exit(main())
