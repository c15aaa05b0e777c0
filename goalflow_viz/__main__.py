from goalflow_viz.cli import main

main()
