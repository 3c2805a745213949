<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler layout of battery /b1 over a ground link: the decimated bhm/ground/... topics of
     ground_relay (run it with methods: [unscented]: PlotJuggler cannot tell the methods of one
     topic apart). File > Load layout, then start the "ROS2 Topic Subscriber". -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="battery b1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.5;0.5">
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="SOC with its ±2σ bounds">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range bottom="0.000000" left="0.000000" right="1.000000" top="1.000000"/>
        <limitY min="0" max="1"/>
        <curve name="/b1/bhm/ground/soc/soc" color="#1f77b4"/>
        <curve name="/b1/bhm/ground/soc/soc_lower" color="#9ecae1"/>
        <curve name="/b1/bhm/ground/soc/soc_upper" color="#9ecae1"/>
        <curve name="/b1/bhm/ground/soc/soc_std" color="#ff7f0e"/>
       </plot>
      </DockArea>
      <DockArea name="Voltage measured and predicted (V)">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range bottom="0.000000" left="0.000000" right="1.000000" top="1.000000"/>
        <limitY/>
        <curve name="/b1/bhm/ground/soc/voltage_v" color="#2ca02c"/>
        <curve name="/b1/bhm/ground/soc/voltage_pred_v" color="#d62728"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="RUL with its bounds (s)">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range bottom="0.000000" left="0.000000" right="1.000000" top="1.000000"/>
        <limitY min="0"/>
        <curve name="/b1/bhm/ground/eod/rul_mean_s" color="#9467bd"/>
        <curve name="/b1/bhm/ground/eod/rul_lower_s" color="#c5b0d5"/>
        <curve name="/b1/bhm/ground/eod/rul_upper_s" color="#c5b0d5"/>
       </plot>
      </DockArea>
      <DockArea name="Warnings: 0 none, 1 low, 2 critical; health 1 good, 5 low, 3 critical">
       <plot style="Steps" mode="TimeSeries" flip_x="false" flip_y="false">
        <range bottom="0.000000" left="0.000000" right="1.000000" top="1.000000"/>
        <limitY/>
        <curve name="/b1/bhm/ground/eod/warning" color="#d62728"/>
        <curve name="/b1/bhm/ground/soc/status" color="#ff7f0e"/>
        <curve name="/b1/bhm/ground/battery_state/power_supply_health" color="#17becf"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/b1/bhm/ground/soc;/b1/bhm/ground/eod;/b1/bhm/ground/battery_state"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <previouslyLoaded_Streamer name="ROS2 Topic Subscriber"/>
 <customMathEquations/>
 <snippets/>
</root>
