from skytool.cli.main import main

main()
