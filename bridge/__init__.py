"""The thin numpy bridge to serial hardware (numpy + pyserial only); see DESIGN.md."""
