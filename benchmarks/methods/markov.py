"""Markov-model methods: chains, semi-Markov chains and the supervised HMM.

Non-oracle methods take their state history from the causal HMM filter (never from
labels); the ``-oracle`` variants read the true labels of the past.
"""

from dvbase.markov import (HMMFilter, HMMPredictor, MarkovChainOraclePredictor, MarkovChainPredictor,
                           SemiMarkovOraclePredictor, SemiMarkovPredictor)

from ..registry import MethodSpec, register

register(MethodSpec(
    "markov", MarkovChainPredictor,
    "first-order Markov chain from the state the causal HMM filter decodes"))
register(MethodSpec(
    "semi-markov", SemiMarkovPredictor,
    "explicit-duration semi-Markov chain (negative-binomial durations) from the state and "
    "time-in-state the causal HMM filter decodes"))
register(MethodSpec(
    "hmm", HMMPredictor,
    "supervised Gaussian HMM: causal filter belief propagated through the chain"))
register(MethodSpec(
    "hsmm", HMMPredictor,
    "explicit-duration HMM: duration-aware causal filter, belief over (state, time-in-state) "
    "propagated",
    presets={"quick": {"duration": "semi-markov"}, "paper": {"duration": "semi-markov"}}))
register(MethodSpec(
    "markov-oracle", MarkovChainOraclePredictor,
    "ORACLE: first-order Markov chain from the true current state"))
register(MethodSpec(
    "semi-markov-oracle", SemiMarkovOraclePredictor,
    "ORACLE: explicit-duration semi-Markov chain from the true state and time spent in it"))
register(MethodSpec(
    "hmm-filter", HMMFilter,
    "causal HMM recognition of the current state (forward filter, no look-ahead)"))
register(MethodSpec(
    "hsmm-filter", HMMFilter,
    "causal duration-aware (explicit-duration HMM) recognition of the current state",
    presets={"quick": {"duration": "semi-markov"}, "paper": {"duration": "semi-markov"}}))
