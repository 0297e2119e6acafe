from services.foxglove.main import main

main()
