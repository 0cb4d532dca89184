"""MCAP logs of fleet runs, one concern per module.

* ``layout``: channel topics, schema names and lookup, metadata records, limits, versions;
* ``errors``: ``LogError``;
* ``messages``: the zentrack Structs of the recorder's own channels (tracking errors, rejected payloads);
* ``foxglove``: the Foxglove message Structs; ``scene``: the reference paths drawn as a ``SceneUpdate``;
* ``writer``: ``LogWriter``; ``reader``: ``McapLog``; ``recover``: ``recover`` of a file cut short;
* ``streams``: each robot's decoded messages and its rebuilt run; ``replay``: republishing onto Zenoh;
* ``process_replay``: a recording fed through a fresh controller (``zentrack log check``).
"""
