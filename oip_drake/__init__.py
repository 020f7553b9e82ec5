"""oip-drake: online goal (intention) estimation of optimal-control agents, built on Drake.

An observed agent is modelled as an optimal-control problem whose goal, dynamics parameters and
cost weights (together theta) are unknown. At every sample the estimator re-solves that problem
over a shifting window of recent observations, differentiates the solution with respect to theta
(Pontryagin Differentiable Programming) and corrects theta with one extended-Kalman-filter
update. Start with :class:`oip_drake.systems.IntentionEstimator` (a Drake ``LeafSystem``) or
:class:`oip_drake.estimator.ShiftingHorizonEstimator` (the same algorithm without Drake's
framework); the models are in :mod:`oip_drake.models`.
"""
