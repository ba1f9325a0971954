"""The robot in simulation: MuJoCo plant, sensor models and emulated joint-board firmware."""
