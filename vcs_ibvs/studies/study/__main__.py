"""``python -m vcs_ibvs.studies.study``: the study's command line (:mod:`.runner`)."""

import sys

from vcs_ibvs.studies.study.runner import main

sys.exit(main())
