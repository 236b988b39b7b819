from quadlink.cli import main

raise SystemExit(main())
