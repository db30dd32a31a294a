<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="oscillator"
    guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
    description="damped oscillator with a cubic spring (hand-written C)"
    generationTool="hand-written" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="oscillator" providesDirectionalDerivative="true"/>
  <UnitDefinitions>
    <Unit name="m"/><Unit name="m/s"/><Unit name="m/s2"/><Unit name="N"/><Unit name="kg"/>
    <Unit name="N/m"/><Unit name="N.s/m"/><Unit name="N/m3"/>
  </UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local" variability="continuous"
        initial="exact" description="position">
      <Real unit="m" start="0" nominal="0.5"/>
    </ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" causality="local"
        variability="continuous" initial="calculated">
      <Real unit="m/s" derivative="1"/>
    </ScalarVariable>
    <ScalarVariable name="v" valueReference="2" causality="local" variability="continuous"
        initial="exact" description="velocity">
      <Real unit="m/s" start="0" nominal="2"/>
    </ScalarVariable>
    <ScalarVariable name="der(v)" valueReference="3" causality="local"
        variability="continuous" initial="calculated">
      <Real unit="m/s2" derivative="3"/>
    </ScalarVariable>
    <ScalarVariable name="F" valueReference="4" causality="input" variability="continuous"
        description="applied force">
      <Real unit="N" start="1" nominal="1"/>
    </ScalarVariable>
    <ScalarVariable name="y" valueReference="5" causality="output" variability="continuous"
        initial="calculated" description="measured position">
      <Real unit="m"/>
    </ScalarVariable>
    <ScalarVariable name="a" valueReference="6" causality="output" variability="continuous"
        initial="calculated" description="acceleration">
      <Real unit="m/s2"/>
    </ScalarVariable>
    <ScalarVariable name="m" valueReference="7" causality="parameter" variability="fixed"
        initial="exact" description="mass">
      <Real unit="kg" start="2"/>
    </ScalarVariable>
    <ScalarVariable name="k" valueReference="8" causality="parameter" variability="fixed"
        initial="exact" description="linear stiffness">
      <Real unit="N/m" start="8"/>
    </ScalarVariable>
    <ScalarVariable name="c" valueReference="9" causality="parameter" variability="fixed"
        initial="exact" description="damping">
      <Real unit="N.s/m" start="1.2"/>
    </ScalarVariable>
    <ScalarVariable name="k3" valueReference="10" causality="parameter" variability="fixed"
        initial="exact" description="cubic stiffness">
      <Real unit="N/m3" start="0.5"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="6" dependencies="1"/>
      <Unknown index="7" dependencies="1 3 5"/>
    </Outputs>
    <Derivatives>
      <Unknown index="2" dependencies="3"/>
      <Unknown index="4" dependencies="1 3 5"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2"/>
      <Unknown index="4"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
