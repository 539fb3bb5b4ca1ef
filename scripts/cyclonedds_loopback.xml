<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS (cyclonedds 11.x from PyPI) kept on loopback, to talk to ROS 2 nodes
     (Fast DDS, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on the same machine:
       CYCLONEDDS_URI=file://$PWD/scripts/cyclonedds_loopback.xml
     Without it Cyclone picks the machine's first non-loopback interface and multicasts there.
     The ROS side must announce 127.0.0.1 too: see fastdds_loopback.xml beside this file.
     Still seen on lo: one 16-byte packet to 239.255.0.1 per participant at start
     (Cyclone's multicast self-check); it does not leave the machine. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo" multicast="false"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <DontRoute>true</DontRoute>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
