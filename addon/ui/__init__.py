"""The user interface: every PropertyGroup (props.py), operators by area, panels, preferences."""
