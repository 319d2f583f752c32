"""The Suspended Aerial Manipulator (thesis chapter 4): the MJX plant and, later, its whole-body control."""
