<?xml version='1.0' encoding='UTF-8'?>
<routes>
  <vTypeDistribution id="fleet">
    <vType id="car" probability="0.5" length="4.5" width="1.8" maxSpeed="45" accel="2.6" decel="4.5" speedFactor="normc(1.05,0.12,0.75,1.35)" vClass="passenger" carFollowModel="Krauss" sigma="0.5" sigmaStep="1" tau="1.0" minGap="2.0" emergencyDecel="9" lcStrategic="1" lcCooperative="1" lcAssertive="1" lcLookaheadLeft="2.0" lcSpeedGainRight="0.5" lcSpeedGain="2.0" lcKeepRight="1.5" />
    <vType id="compact" probability="0.12" length="3.9" width="1.7" maxSpeed="42" accel="2.2" decel="4.5" speedFactor="normc(1.0,0.1,0.75,1.3)" vClass="passenger" carFollowModel="Krauss" sigma="0.5" sigmaStep="1" tau="1.0" minGap="2.0" emergencyDecel="9" lcStrategic="1" lcCooperative="1" lcAssertive="1" lcLookaheadLeft="2.0" lcSpeedGainRight="0.5" lcSpeedGain="1.5" lcKeepRight="2.0" />
    <vType id="suv" probability="0.22" length="5.1" width="2" maxSpeed="42" accel="2.3" decel="4.5" speedFactor="normc(1.02,0.11,0.75,1.3)" vClass="passenger" carFollowModel="Krauss" sigma="0.5" sigmaStep="1" tau="1.1" minGap="2.0" emergencyDecel="9" lcStrategic="1" lcCooperative="1" lcAssertive="1" lcLookaheadLeft="2.0" lcSpeedGainRight="0.5" lcSpeedGain="1.8" lcKeepRight="1.5" />
    <vType id="truck" probability="0.1" length="9.5" width="2.4" maxSpeed="29" accel="1.2" decel="4" speedFactor="normc(0.92,0.05,0.8,1.0)" carFollowModel="Krauss" sigma="0.3" sigmaStep="1" minGap="2.5" emergencyDecel="7" lcStrategic="1" lcCooperative="1" lcAssertive="1" lcSpeedGainRight="0.1" vClass="truck" tau="1.4" lcSpeedGain="0.4" lcKeepRight="2.5" />
    <vType id="semi" probability="0.06" length="16.5" width="2.55" maxSpeed="27" accel="0.8" decel="3.5" speedFactor="normc(0.88,0.04,0.8,0.95)" carFollowModel="Krauss" sigma="0.3" sigmaStep="1" minGap="2.5" emergencyDecel="7" lcStrategic="1" lcCooperative="1" lcAssertive="1" lcSpeedGainRight="0.1" vClass="trailer" tau="1.6" lcSpeedGain="0.2" lcKeepRight="3.0" />
  </vTypeDistribution>
  <route id="main" edges="run_in upstream acceleration downstream" />
  <route id="ramp" edges="ramp acceleration downstream" />
  <flow id="main0" type="fleet" route="main" begin="0" end="300" period="exp(1.55556)" departLane="random" departSpeed="max" departPos="base" />
  <flow id="ramp0" type="fleet" route="ramp" begin="0" end="300" period="exp(0.222222)" departLane="0" departSpeed="max" departPos="base" />
  <flow id="main1" type="fleet" route="main" begin="300" end="600" period="exp(1.72222)" departLane="random" departSpeed="max" departPos="base" />
  <flow id="ramp1" type="fleet" route="ramp" begin="300" end="600" period="exp(0.277778)" departLane="0" departSpeed="max" departPos="base" />
  <flow id="main2" type="fleet" route="main" begin="600" end="900" period="exp(1.55556)" departLane="random" departSpeed="max" departPos="base" />
  <flow id="ramp2" type="fleet" route="ramp" begin="600" end="900" period="exp(0.222222)" departLane="0" departSpeed="max" departPos="base" />
  <flow id="main3" type="fleet" route="main" begin="900" end="1020" period="exp(1.72222)" departLane="random" departSpeed="max" departPos="base" />
  <flow id="ramp3" type="fleet" route="ramp" begin="900" end="1020" period="exp(0.277778)" departLane="0" departSpeed="max" departPos="base" />
</routes>