"""Deploying a fleet over hosts (``zentrack deploy render``): one self-contained folder per host of a plan.

* ``render``: the folders (the fleet file, certificates, Zenoh files, units, start.sh) and each host's processes;
* ``zenoh_files``: the routers' and services' Zenoh configurations, the access-control policy, usrpwd's logins;
* ``host_units``: a host's processes as systemd units and as one start.sh;
* ``make-certs.sh``: a link to deploy/make-certs.sh (package data), run for the certificates.
"""
