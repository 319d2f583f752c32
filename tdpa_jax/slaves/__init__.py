"""Slaves behind the SE(3) loop's slave interface: ``sam`` (the Suspended Aerial Manipulator in MJX)."""
