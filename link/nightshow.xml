<?xml version="1.0"?>
<!-- nightshow fleet dialect: MAVLink common plus the show's own messages (ids 53000+). -->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>53</dialect>
  <enums>
    <enum name="NS_MODE">
      <description>High-level flight mode (paper Fig. 20 and Table 1) and the precautions that override it.</description>
      <entry value="0" name="NS_MODE_STANDBY"><description>S0: on the ground, idle.</description></entry>
      <entry value="1" name="NS_MODE_TAKEOFF"><description>S1: climbing to the take-off height.</description></entry>
      <entry value="2" name="NS_MODE_RENDEZVOUS"><description>S2: flying to the rendezvous point.</description></entry>
      <entry value="3" name="NS_MODE_HOLD"><description>S2: holding until the path starts.</description></entry>
      <entry value="4" name="NS_MODE_PATH"><description>S3: performing the path.</description></entry>
      <entry value="5" name="NS_MODE_RETURN_HOME"><description>S4: returning home on the own route.</description></entry>
      <entry value="6" name="NS_MODE_LAND"><description>Landing on the pad.</description></entry>
      <entry value="7" name="NS_MODE_LANDED"><description>On the pad, motors off.</description></entry>
      <entry value="8" name="NS_MODE_SAFETY_LANDING"><description>Precaution: land on the spot.</description></entry>
      <entry value="9" name="NS_MODE_SAFETY_DESCENDING"><description>Precaution: descend without GPS.</description></entry>
      <entry value="10" name="NS_MODE_TERMINATED"><description>Precaution: motors cut.</description></entry>
      <entry value="11" name="NS_MODE_POSITION_HOLD"><description>Off the show on the operator's hold: hovering where it stopped.</description></entry>
    </enum>
    <enum name="NS_LL_FLAG" bitmask="true">
      <description>Low-level autopilot status word (paper 7.2.5(4)): 16 bits.</description>
      <entry value="1" name="NS_LL_ARMED"><description>Motors armed.</description></entry>
      <entry value="2" name="NS_LL_GEOFENCE_SOFT"><description>Soft geofence breached.</description></entry>
      <entry value="4" name="NS_LL_GEOFENCE_HARD"><description>Hard geofence breached.</description></entry>
      <entry value="8" name="NS_LL_FAILSAFE"><description>A precaution is active.</description></entry>
      <entry value="16" name="NS_LL_HIGHLEVEL_FAULT"><description>High-level autopilot faulty or silent.</description></entry>
      <entry value="32" name="NS_LL_BATTERY_LOW"><description>Battery low.</description></entry>
      <entry value="64" name="NS_LL_BATTERY_CRITICAL"><description>Battery critical.</description></entry>
      <entry value="128" name="NS_LL_GPS_BAD"><description>No usable GPS fix.</description></entry>
      <entry value="256" name="NS_LL_RTK_LOST"><description>RTK lost; backup GPS in use.</description></entry>
      <entry value="512" name="NS_LL_IMU1_BAD"><description>Primary IMU failed or stuck.</description></entry>
      <entry value="1024" name="NS_LL_IMU2_BAD"><description>Secondary IMU failed or stuck.</description></entry>
      <entry value="2048" name="NS_LL_RC_LOST"><description>RC link lost.</description></entry>
      <entry value="4096" name="NS_LL_GCS_LOST"><description>Ground station silent for over 10 s.</description></entry>
      <entry value="8192" name="NS_LL_PREFLIGHT_OK"><description>Pre-flight checks passed.</description></entry>
      <entry value="16384" name="NS_LL_TRACKING_ERROR"><description>Tracking error over its threshold.</description></entry>
      <entry value="32768" name="NS_LL_ATTITUDE_LIMIT"><description>Attitude beyond 45 degrees.</description></entry>
    </enum>
    <enum name="NS_COMMAND">
      <description>Fleet commands.</description>
      <entry value="1" name="NS_CMD_PREFLIGHT_CHECK"><description>Run the pre-flight checks.</description></entry>
      <entry value="2" name="NS_CMD_ARM"><description>Arm the motors.</description></entry>
      <entry value="3" name="NS_CMD_LAND"><description>Land now.</description></entry>
      <entry value="4" name="NS_CMD_RETURN_HOME"><description>Return home on the own route.</description></entry>
      <entry value="5" name="NS_CMD_TERMINATE"><description>Cut the motors.</description></entry>
      <entry value="6" name="NS_CMD_ABORT"><description>Abort a scheduled take-off.</description></entry>
      <entry value="7" name="NS_CMD_TAKEOFF"><description>Acknowledges an NS_TAKEOFF.</description></entry>
      <entry value="8" name="NS_CMD_ORIGIN_SYNC"><description>Acknowledges an NS_ORIGIN_SYNC.</description></entry>
      <entry value="9" name="NS_CMD_HOLD"><description>Leave the show, stop and hover where it is (then land or return home).</description></entry>
    </enum>
    <enum name="NS_RESULT">
      <description>Outcome of a command.</description>
      <entry value="0" name="NS_RESULT_ACCEPTED"><description>Accepted.</description></entry>
      <entry value="1" name="NS_RESULT_REJECTED"><description>Refused in the current state.</description></entry>
      <entry value="2" name="NS_RESULT_FAILED"><description>Tried and failed (e.g. a pre-flight check).</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="53000" name="NS_FLEET_STATUS">
      <description>One drone's status for the ground station health tile, sent at 10 Hz.</description>
      <field type="uint64_t" name="utc_ms" units="ms">Drone's UTC time.</field>
      <field type="int32_t" name="x_mm" units="mm">Show-frame x.</field>
      <field type="int32_t" name="y_mm" units="mm">Show-frame y.</field>
      <field type="int32_t" name="z_mm" units="mm">Show-frame z (up).</field>
      <field type="int32_t" name="utc_offset_us" units="us">Clock offset estimate against the ground station.</field>
      <field type="uint32_t" name="firmware_commit">First 8 hex digits of the firmware commit.</field>
      <field type="uint16_t" name="ll_flags" enum="NS_LL_FLAG" display="bitmask">Low-level status word.</field>
      <field type="uint16_t" name="heading_cdeg" units="cdeg">Heading, 0-35999.</field>
      <field type="uint16_t" name="battery_mv" units="mV">Battery voltage.</field>
      <field type="uint16_t" name="tracking_error_mm" units="mm">Distance from the reference.</field>
      <field type="uint8_t" name="mode" enum="NS_MODE">High-level mode.</field>
      <field type="uint8_t" name="satellites">Satellites used.</field>
      <field type="uint8_t" name="fix_type" enum="GPS_FIX_TYPE">GPS fix type.</field>
      <field type="uint8_t" name="firmware_dirty">1 when the firmware has changes after its commit.</field>
      <field type="uint8_t[8]" name="show_hash">First 8 bytes of the loaded show's source SHA-256.</field>
      <extensions/>
      <field type="int16_t" name="vx_cms" units="cm/s">Estimated show-frame x velocity.</field>
      <field type="int16_t" name="vy_cms" units="cm/s">Estimated show-frame y velocity.</field>
      <field type="int16_t" name="vz_cms" units="cm/s">Estimated show-frame z velocity (up).</field>
    </message>
    <message id="53001" name="NS_TAKEOFF">
      <description>takeoff(h, t1, n, t2): climb to h at UTC t1, start path n at UTC t2 (paper 6.4).</description>
      <field type="uint64_t" name="t1_utc_ms" units="ms">UTC of take-off.</field>
      <field type="uint64_t" name="t2_utc_ms" units="ms">UTC of the path start.</field>
      <field type="uint16_t" name="seq">Command sequence number.</field>
      <field type="uint16_t" name="height_cm" units="cm">Take-off height h.</field>
      <field type="uint8_t" name="target_system">Drone, or 0 for every drone.</field>
      <field type="uint8_t" name="path_id">Path number n.</field>
    </message>
    <message id="53002" name="NS_ORIGIN_SYNC">
      <description>Leader's position and heading, the origin of the shared frame (paper 6.1.1).</description>
      <field type="int32_t" name="lat_e7" units="degE7">Latitude.</field>
      <field type="int32_t" name="lon_e7" units="degE7">Longitude.</field>
      <field type="int32_t" name="amsl_mm" units="mm">Altitude above mean sea level.</field>
      <field type="uint16_t" name="seq">Command sequence number.</field>
      <field type="uint16_t" name="heading_cdeg" units="cdeg">Leader heading.</field>
      <field type="uint8_t" name="target_system">Drone, or 0 for every drone.</field>
    </message>
    <message id="53003" name="NS_FLEET_COMMAND">
      <description>A fleet command for one drone or every drone.</description>
      <field type="uint16_t" name="seq">Command sequence number.</field>
      <field type="uint8_t" name="target_system">Drone, or 0 for every drone.</field>
      <field type="uint8_t" name="command" enum="NS_COMMAND">The command.</field>
    </message>
    <message id="53004" name="NS_COMMAND_ACK">
      <description>A drone's answer to a command.</description>
      <field type="uint16_t" name="seq">Sequence number of the command answered.</field>
      <field type="uint8_t" name="command" enum="NS_COMMAND">Command answered.</field>
      <field type="uint8_t" name="result" enum="NS_RESULT">Outcome.</field>
      <field type="char[24]" name="reason">Why, when refused or failed.</field>
    </message>
    <message id="53005" name="NS_PLAN">
      <description>A drone's predicted trajectory, for the others' collision avoidance (the NMPC paper's information exchange): sent at 10 Hz while the drone is off its compiled path or giving way; the ground station relays it to the drones near it.</description>
      <field type="uint64_t" name="t0_utc_ms" units="ms">UTC of the prediction; the first point is one interval later.</field>
      <field type="int32_t" name="x_mm" units="mm">First point, show-frame x.</field>
      <field type="int32_t" name="y_mm" units="mm">First point, show-frame y.</field>
      <field type="int32_t" name="z_mm" units="mm">First point, show-frame z (up).</field>
      <field type="int16_t[57]" name="deltas_cm" units="cm">Points 2..20 as x, y, z from the first point.</field>
      <field type="uint8_t" name="drone">The drone whose prediction this is.</field>
      <field type="uint8_t" name="points">Points in the prediction, 1..20.</field>
      <field type="uint8_t" name="dt_cs" units="cs">Interval between points.</field>
      <field type="uint8_t" name="flags">Bit 0: it has the right of way (in a precaution, or stuck); bit 1: it is off its compiled path.</field>
    </message>
  </messages>
</mavlink>
