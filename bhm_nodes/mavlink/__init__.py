"""MAVLink for the battery monitor, without ROS: `battery` packs the estimates into
BATTERY_STATUS fields and unpacks an autopilot's BATTERY_STATUS / SYS_STATUS into readings (pure
functions on numbers and field mappings); `link` is a pymavlink connection speaking MAVLink 2."""
