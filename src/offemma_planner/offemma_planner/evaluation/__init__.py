"""What the replay and the scenarios both use, no ROS: bags read (`bags`) and written
(`make_bag`, with the synthetic `drives` and `scene`), plans scored against the recorded
future (`scoring`), report tables (`report`) and plots (`plots`)."""
