"""ROS 2 launch file of the sample graph: replay, estimator, prognoser and recorder of battery /b1.

The graph of `bhm-launch config/launch_sample.yaml`, for a ROS 2 Jazzy install (`ros2 launch`
is not available from PyPI; `bhm-launch` does not need it):

    ros2 launch bhm_nodes bhm.launch.py
    ros2 launch bhm_nodes bhm.launch.py bag:=flight.mcap rate:=1.0 record:=runs/flight
    ros2 launch bhm_nodes bhm.launch.py use_sim_time:=true ground_station:=true

Arguments: `bag` (a recording for `sensor_replay`; the sample flight by default), `rate`
(replay speed factor), `namespace` (the battery's, `b1`), `record` (the recorder's output bag;
'' = no recorder), `use_sim_time` (the replay publishes its recording time on `/clock` and the
other nodes run on it), `ground_station` (also `ground_relay`, the 1 Hz `bhm/ground/...`
topics, and `foxglove_server` on port `foxglove_port`). The graph ends when the replay does.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = 'bhm_nodes'


def generate_launch_description() -> LaunchDescription:
    share = get_package_share_directory(PACKAGE)
    config = os.path.join(share, 'config')
    namespace = LaunchConfiguration('namespace')
    record = LaunchConfiguration('record')
    sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    ground = IfCondition(LaunchConfiguration('ground_station'))
    arguments = [
        DeclareLaunchArgument('bag', default_value=os.path.join(share, 'bags', 'sample_flight'),
                              description='recording replayed (bag, CSV or flight log)'),
        DeclareLaunchArgument('rate', default_value='20.0', description='replay speed factor'),
        DeclareLaunchArgument('namespace', default_value='b1', description="the battery's"),
        DeclareLaunchArgument('record', default_value='runs/sample_run',
                              description="recorder's output bag ('' = no recorder)"),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='run on the replay\'s /clock'),
        DeclareLaunchArgument('ground_station', default_value='false',
                              description='also ground_relay and foxglove_server'),
        DeclareLaunchArgument('foxglove_port', default_value='8765',
                              description="foxglove_server's TCP port"),
    ]
    replay = Node(
        package=PACKAGE, executable='sensor_replay', name='replay', namespace=namespace,
        output='screen',
        parameters=[os.path.join(config, 'sensor_replay.yaml'), {
            'file': LaunchConfiguration('bag'),
            'rate': ParameterValue(LaunchConfiguration('rate'), value_type=float),
            # The estimator, and the recorder when there is one.
            'wait_for_subscribers': ParameterValue(
                PythonExpression(["2 if '", record, "' else 1"]), value_type=int),
            'start_delay_s': 1.0,
            # The replay is the clock: it runs on the wall clock and publishes its own.
            'publish_clock': sim_time}])
    nodes = [
        Node(package=PACKAGE, executable='estimator', name='estimator', namespace=namespace,
             output='screen',
             parameters=[os.path.join(config, 'estimator.yaml'), {'use_sim_time': sim_time}]),
        # The unscented predictor flies the mission's plan; voltage_sim_mean_power forecasts
        # from the recent mean power for comparison.
        Node(package=PACKAGE, executable='prognoser', name='prognoser', namespace=namespace,
             output='screen',
             parameters=[os.path.join(config, 'prognoser.yaml'), {
                 'period_s': 30.0,
                 'flight_plan': os.path.join(config, 'missions', 'sample_flight.yaml'),
                 'use_sim_time': sim_time}]),
        Node(package=PACKAGE, executable='recorder', name='recorder', namespace=namespace,
             output='screen', condition=IfCondition(PythonExpression(["'", record, "' != ''"])),
             parameters=[{'output': record, 'use_sim_time': sim_time}]),
        replay,
        Node(package=PACKAGE, executable='ground_relay', name='ground_relay',
             namespace=namespace, output='screen', condition=ground,
             parameters=[{'period_s': 1.0, 'use_sim_time': sim_time}]),
        Node(package=PACKAGE, executable='foxglove_server', name='foxglove_server',
             namespace=namespace, output='screen', condition=ground,
             parameters=[{'port': ParameterValue(LaunchConfiguration('foxglove_port'),
                                                 value_type=int),
                          'use_sim_time': sim_time}]),
    ]
    stop_with_replay = RegisterEventHandler(OnProcessExit(
        target_action=replay, on_exit=[EmitEvent(event=Shutdown(reason='replay finished'))]))
    return LaunchDescription([*arguments, *nodes, stop_with_replay])
