"""The operator's side: what a GCS, an MQTT dashboard or the pilot's sticks may ask of a mission.

`control` decides (one rule set for every channel); `mavlink_desk`, `mqtt_link` and `rc` carry the
requests in.
"""
