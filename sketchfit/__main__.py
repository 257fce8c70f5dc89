from sketchfit.cli import main

raise SystemExit(main())
