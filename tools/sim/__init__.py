"""The closed loop in MuJoCo: the robot's MuJoCo model (`mjmodel`), the scenario's set-points
(`scenario`), the controller behind the loop (`controller`), the loop itself (`loop`), what it
records (`record`), the log on disk (`logs`), what is read off a run (`metrics`), the contact
scenes and their energy audit (`interaction`), and plants that are not the model (`plant/`)."""
