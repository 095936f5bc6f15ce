"""The control library every app is built on (standard library only, it runs on the robot):

* ``angles``: TWO_PI, wrap_angle, reverse_gear, beam directions;
* ``drive``: twist <-> wheels, the wheel cap that keeps the curvature, the braking governor,
  the slew limit, and ``Drive`` that chains them;
* ``avoid``: keep-right jam resolution, proximity hits on a seen robot, seed 000's obstacle term;
* ``consensus``: total energy from the radio, the chirality vote and mirror pull;
* ``formation``: the seed-000 polygon's graph, its false-formation adaptation, stall kick and
  target input;
* ``lattice``: seed 004's lattice geometry (local interaction, sectors, passage, group search);
* ``paths``: waypoint pursuit and the wedge slots;
* ``dwa``: a candidate arc's contact, stopping margin and free path (lft's dynamic window);
* ``fov``: proximity hits that are not robots, the obstacle density of a field of view;
* ``headings``: relative headings from exchanged bearings, the leader's through hops;
* ``transform``: seed 001's formation transformation (eq. 11) and its eq. 9 check;
* ``potential``: seed 003's artificial potential field;
* ``radio``: each app's radio payload codec on the message catalogue's scales;
* ``sensing``: readings as sorted points, goal beacons, proximity beams and obstacle points.

Apps import only ``firmware_py.app``, ``firmware_py.params`` and this package.
"""
from __future__ import annotations

from . import (angles, avoid, consensus, drive, dwa, formation, fov, headings, lattice, paths,  # noqa: F401
               potential, radio, sensing, transform)
from .angles import HALF_PI, PI, TWO_PI, beam_trig, reverse_gear, wrap_angle  # noqa: F401
