from ctrlgraph.cli import main

raise SystemExit(main())
