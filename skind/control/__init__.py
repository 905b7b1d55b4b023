"""Joint-velocity controllers: ``none`` (IK reference), ``qp`` (velocity dampers), ``flacco``.

Every controller follows :class:`~skind.control.base.Controller`: once per cycle, after
``kin.update(q)``, ``compute`` writes a joint-velocity command inside the
:class:`~skind.control.base.JointVelocityBox` and returns a
:class:`~skind.control.base.ControlStatus`.

Build one with :func:`skind.control.factory.make_controller`. This package module imports
nothing, so that importing one controller module does not import them all.
"""
