<?xml version="1.0"?>
<package format="2">
  <name>drake_constrained_models</name>
  <version>0.1.0</version>
  <description>Robot models of drake-constrained, written from published kinematic data.</description>
  <maintainer email="dev@drake-constrained.invalid">drake-constrained</maintainer>
  <license>BSD-3-Clause</license>
</package>
