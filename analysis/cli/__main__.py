from qlab.analysis.cli import main

main()
