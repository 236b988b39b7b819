from sitl_mock.cli import main

raise SystemExit(main())
