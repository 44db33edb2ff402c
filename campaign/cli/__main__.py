"""``python -m campaign.cli``: the same as the ``ccm-campaign`` console script."""

import sys

from campaign.cli import main

sys.exit(main())
