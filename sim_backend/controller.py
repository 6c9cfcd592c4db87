"""One-sample-at-a-time controller and simulated servo, for the real-time loop.

Both call the same compiled per-step functions as :func:`sim_backend.simulate`, so a
loop stepped from Python reproduces a simulated run sample for sample::

    ctrl, servo = Controller(params, law), ServoPlant(params)
    for k in range(n + 1):
        f = subject.force(k * params.dt, servo.x, servo.v)   # sample force, encoder
        x, v = servo.x, servo.v
        vc = ctrl.step(k, f, x)                                # steps 2-4
        a = (vc - v) / params.servo_tau
        if k < n:
            servo.step(vc)                                     # step 5
"""

from __future__ import annotations

from .kernel import controller_sample, servo_advance
from .params import AssistParams, ConstantMass, ExponentialMass, MassLaw

__all__ = ["Controller", "ServoPlant"]


class Controller:
    """The sampled admittance controller of docs/model.md steps 2-4, one step at a time (used by RealtimeLoop).

    Parameters
    ----------
    params : AssistParams
        Rig parameters (dt, gain, mu, m2, g, v_eps are used).
    law : ConstantMass or ExponentialMass
        Mass law for m1.

    Attributes
    ----------
    xd, vd : float
        Controller state: at t_k before :meth:`step`, at t_{k+1} after it.
    m1 : float
        m1(t_k) of the last step (the law's initial value before any step).
    t_on : float or None
        Trigger time of the exponential law, None until triggered.
    vc : float
        Command of the last step.
    """

    def __init__(self, params: AssistParams, law: MassLaw):
        if not isinstance(params, AssistParams):
            raise TypeError("params must be an AssistParams")
        if not isinstance(law, (ConstantMass, ExponentialMass)):
            raise TypeError("law must be ConstantMass or ExponentialMass")
        self.params = params
        self.law = law
        self._pv = params.vector()
        self._lv = law.vector()
        self.reset()

    def reset(self) -> None:
        """Return to rest at zero and clear the trigger.

        Returns
        -------
        None
        """
        self.xd = 0.0
        self.vd = 0.0
        self.vc = 0.0
        self._triggered = False
        self._t_on = 0.0
        self.m1 = float(self.law.m1 if isinstance(self.law, ConstantMass) else self.law.final + self.law.amplitude)

    @property
    def t_on(self) -> float | None:
        """Trigger time of the exponential law (s), or None."""
        return self._t_on if self._triggered else None

    def step(self, k: int, f: float, x: float) -> float:
        """Run sample k: command (Eq. 6), mass law, RK4 advance of (xd, vd) over [t_k, t_k + dt).

        Parameters
        ----------
        k : int
            Sample index, ``t_k = k * dt``.
        f : float
            Load force sample f_k, N.
        x : float
            Slider position sample x_k, m.

        Returns
        -------
        float
            The command vc_k to hold over the step, m/s.
        """
        vc, m1, xd, vd, trig, t_on = controller_sample(
            self._pv, self._lv, int(k), float(f), self.xd, self.vd, float(x), self._triggered, self._t_on
        )
        self.vc, self.m1, self.xd, self.vd = vc, m1, xd, vd
        self._triggered, self._t_on = trig, t_on
        return vc


class ServoPlant:
    """Simulated velocity-mode servo (docs/model.md step 5).

    Parameters
    ----------
    params : AssistParams
        Rig parameters (dt, servo_tau are used).

    Attributes
    ----------
    x, v : float
        Slider position (m) and velocity (m/s).
    """

    def __init__(self, params: AssistParams):
        if not isinstance(params, AssistParams):
            raise TypeError("params must be an AssistParams")
        self.params = params
        self._pv = params.vector()
        self.reset()

    def reset(self) -> None:
        """Return to rest at zero.

        Returns
        -------
        None
        """
        self.x = 0.0
        self.v = 0.0

    def step(self, vc: float) -> None:
        """RK4-advance (x, v) over one dt with the command held.

        Parameters
        ----------
        vc : float
            Commanded velocity, m/s.

        Returns
        -------
        None
        """
        self.x, self.v = servo_advance(self._pv, self.x, self.v, float(vc))

    def acceleration(self, vc: float) -> float:
        """Slider acceleration ``(vc - v) / servo_tau`` at the current state.

        Parameters
        ----------
        vc : float
            Commanded velocity, m/s.

        Returns
        -------
        float
            Acceleration, m/s^2.
        """
        return (float(vc) - self.v) / self.params.servo_tau
