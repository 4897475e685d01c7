"""Contact scenes of the scenario (gen/spec/scene.py) in the MuJoCo plant: `table`."""
