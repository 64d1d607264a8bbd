"""The generic robot FMUs' pythonfmu slaves: `<Model>Plant` (plant_slave.py) and
`<Model>Controller` (controller_slave.py) for any robot file, their variables from
fmu_src/robot/interface.py; built by fmu_src/robot_build.py with the robot file in resources."""
