from services.ros2.main import main

main()
