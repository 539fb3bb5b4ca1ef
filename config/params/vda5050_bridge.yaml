# VDA 5050 master bridge parameters (agv_fleet_manager/ros/config.py: BRIDGE_PARAMS has ranges
# and docs). The broker password is never a parameter: VDA5050_MQTT_PASSWORD (password_env) or
# the first line of password_file.
#   VDA5050_MQTT_PASSWORD=... ros2 run agv_fleet_manager vda5050_bridge --ros-args \
#     --params-file config/params/vda5050_bridge.yaml -p broker_url:=mqtt://fleet@127.0.0.1:1883
vda5050_bridge:
  ros__parameters:
    plant_file: paper
    # agv_ids: [agv01, agv02]      # default (unset): the plant file's fleet
    agv_topic_prefix: /agv
    frame_id: map
    broker_url: mqtt://127.0.0.1:1883   # mqtts://host:8883 for TLS; no password in the URL
    username: ''                 # '' : the URL's user
    password_file: ''            # first line = the password; '' : use password_env
    password_env: VDA5050_MQTT_PASSWORD
    ca_file: ''                  # TLS: the CA that signs the broker's certificate
    cert_file: ''                # TLS client authentication: certificate and key
    key_file: ''
    interface_name: ''           # '' : uagv (2.1), vda5050 (3.0)
    major_version: 2             # 2: VDA 5050 2.1, 3: VDA 5050 3.0
    manufacturer: ''             # '' with serial_numbers unset: any manufacturer
    # serial_numbers: [SN01, SN02]   # per AGV; unset: a vehicle whose serialNumber is the AGV id
    map_id: ''                   # '' : the plant's name
    period_s: 3.0                # the planner's period: cells up to stamp + this are released
    publish_period_s: 0.1        # AgvStates at each multiple of this (divides 1 s)
    stale_after_s: 1.0           # no state for this long: the AGV is an obstacle
    resend_after_s: 1.0          # unconfirmed orders / instant actions are sent again after this
    allowed_deviation_m: 0.3     # allowedDeviationXY of the order nodes, m
    station_type: floor          # stationType of pick/drop ('' : left out; 2.1 needs it for pick)
    load_type: EPAL              # loadType of pick/drop ('' : left out; 2.1 needs it for pick)
    request_factsheet: true      # factsheetRequest when a vehicle comes online
