from services.fuser.main import main

main()
