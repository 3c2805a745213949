# End-of-discharge (EOD) and remaining-useful-life (RUL) prediction of one battery,
# published by the bhm_nodes prognoser on bhm/eod.
#
# header.stamp    stamp of the SocEstimate the prediction starts from (t_now)
# header.frame_id the battery's id
# All times are seconds (float64) on the clock of header.stamp; RUL = EOD - t_now. The EOD is
# given once, in seconds: eod_mean_s is the stamp of the predicted end as a number.
std_msgs/Header header

uint8 WARNING_NONE = 0
uint8 WARNING_LOW = 1          # RUL or SOC below its warning threshold
uint8 WARNING_CRITICAL = 2     # RUL or SOC below its critical threshold

string method                  # prediction method, e.g. soc_slope_ema, voltage_sim_mean_power
string criterion               # what ends the discharge first at the mean: voltage, soc, or none

float64 eod_mean_s             # predicted EOD time, s (same clock as header.stamp)
float64 eod_median_s
float64 eod_lower_s            # lower bound of the EOD distribution, s
float64 eod_upper_s            # upper bound of the EOD distribution, s
float64 rul_mean_s             # remaining useful life, s
float64 rul_median_s
float64 rul_lower_s
float64 rul_upper_s
float64 bounds_probability     # probability mass intended between lower and upper (e.g. 0.95)

uint32 n_simulations           # forward simulations behind this prediction (1 for extrapolation)
uint32 n_reached               # how many of them reached EOD within the horizon
bool horizon_reached           # true if some simulation reached EOD within horizon_s
float64 horizon_s              # how far ahead the prediction looked, s

float64 v_eod_v                # voltage cut-off, V (pack)
float64 soc_floor              # SOC floor, fraction
float64 future_power_w         # mean future load assumed, W (NaN if the load is a current)
float64 future_current_a       # mean future load assumed, A, positive = discharge (NaN if a power)

uint8 warning                  # one of WARNING_*
string warning_message
