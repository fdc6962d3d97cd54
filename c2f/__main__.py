from c2f.cli.main import main

raise SystemExit(main())
