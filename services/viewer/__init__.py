"""The live viewer: a running fleet served to Foxglove over its WebSocket protocol.

* ``logic``: its decisions without Zenoh or a server (each robot's latest state in, frames out);
  ``latest``: the fleet's newest odometry and references as columns; ``fleet_frames``, ``trail``,
  ``encoded``: the frames' messages, a whole fleet's JSON at once;
* ``intake``: the newest payload of each key; ``server``: the foxglove-sdk WebSocket server;
  ``address``: where it serves; ``layout``: a Foxglove layout for the derived channels;
* ``node``: the fleet's Zenoh traffic in, the server out.
"""
