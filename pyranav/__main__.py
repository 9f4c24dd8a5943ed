from pyranav.cli import main

raise SystemExit(main())
