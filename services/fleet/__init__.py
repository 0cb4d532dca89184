"""Running a fleet's services as processes on one host.

* ``launcher``: a fleet run (``zentrack fleet launch``): the process table, started, watched, stopped;
* ``service_args``: each service's command line as a Struct; ``manager``: the processes, by their ids;
* ``monitor``: each robot's metrics as the run goes, and who is alive;
* ``supervision``: when a dead service is restarted; ``respawn``: what it is restarted with;
* ``router``: a Zenoh router in a zentrack process (``zentrack router``).
"""
