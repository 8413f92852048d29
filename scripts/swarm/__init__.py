"""The launcher's parts: the launch spec (options, validation, argv), process supervision, the opt-in
fork spawner, Fast DDS shared-memory hygiene and the domain claim.  No module here imports rclpy."""
