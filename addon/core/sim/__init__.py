"""IMU tensor -> what real devices would report: used by the demo, replay and tests."""
