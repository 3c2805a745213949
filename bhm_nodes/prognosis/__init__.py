"""End-of-discharge (EOD) and remaining-useful-life prediction, without ROS.

- `predictors`: the predictors, one interface `predict(estimate, load) -> EodDistribution`;
- `distribution`: `EodDistribution`, the one result, and its statistics;
- `simulation`: the one simulation to the cut-off (`simulate_to_eod`, `CutOff`);
- `sigma_points`: the unscented transform's points over the state and the load;
- `prognoser`: `Prognoser`, the stream of estimates into predictions (node and offline).
"""
from bhm_nodes.prognosis.distribution import CRITERIA, EodDistribution
from bhm_nodes.prognosis.predictors import (MonteCarloPredictor, Predictor, RecentLoad,
                                            SocTrendPredictor, UnscentedPredictor)
from bhm_nodes.prognosis.prognoser import METHOD_NAMES, Prognoser, PrognoserConfig
from bhm_nodes.prognosis.simulation import CutOff, EodSimulation, constant_load, simulate_to_eod

__all__ = ['CRITERIA', 'METHOD_NAMES', 'CutOff', 'EodDistribution', 'EodSimulation',
           'MonteCarloPredictor', 'Predictor', 'Prognoser', 'PrognoserConfig', 'RecentLoad',
           'SocTrendPredictor', 'UnscentedPredictor', 'constant_load', 'simulate_to_eod']
