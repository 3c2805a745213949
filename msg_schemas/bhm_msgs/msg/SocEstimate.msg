# State-of-charge estimate of one battery, published by the bhm_nodes estimator on bhm/soc.
#
# header.stamp    stamp of the sensor_msgs/BatteryState this estimate answers (not the wall clock)
# header.frame_id the battery's id (the estimator's battery_id parameter)
std_msgs/Header header

uint8 STATUS_OK = 0
uint8 STATUS_WARN = 1
uint8 STATUS_ERROR = 2

float64 soc                    # state of charge, fraction in [0, 1]
float64 soc_std                # one standard deviation of soc, fraction
float64 soc_lower              # soc - 2 soc_std, clipped to [0, 1]
float64 soc_upper              # soc + 2 soc_std, clipped to [0, 1]
float64 charge_ah              # remaining charge, soc * capacity_ah, Ah
float64 capacity_ah            # usable capacity of the battery (pack), Ah

float64 voltage_v              # measured terminal voltage, V
float64 current_a              # measured current, A, negative when discharging (as BatteryState.current)
float64 power_w                # voltage_v * current_a, W: negative when discharging, as current_a
float64 voltage_pred_v         # model terminal voltage at the estimated state and measured current, V
float64 innovation_v           # measured minus predicted voltage before the update, V (0 for cc)
float64 innovation_std_v       # standard deviation of the innovation, V (0 for cc)

string[] state_names           # names of the filter state, e.g. [soc, up_v]
float64[] state                # filter state, in the order of state_names, SI units
float64[] covariance           # state covariance, row-major, len(state)^2

string model                   # battery model, e.g. thevenin
string estimator               # estimation method, e.g. cc, ekf
uint8 status                   # one of STATUS_*
string status_message          # why the status is not OK, empty when OK
