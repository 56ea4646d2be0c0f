<?xml version="1.0"?>
<!-- An excerpt of the CF Standard Name Table, written for cvr's tests: the standard names that
     tests/test_metadata.py's NetCDF file uses, each with its canonical units as the table gives
     them, in the table's XML layout, so that cfchecker checks the file without the network
     (it downloads the whole table otherwise). Add an entry here when a test uses a new name. -->
<standard_name_table xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="cf-standard-name-table-1.1.xsd">
   <version_number>cvr-tests-excerpt</version_number>
   <last_modified>2026-12-18T00:00:00Z</last_modified>
   <institution>cvr</institution>
   <contact>see docs/formats.md</contact>
   <entry id="air_potential_temperature"><canonical_units>K</canonical_units><grib></grib><amip></amip><description></description></entry>
   <entry id="altitude"><canonical_units>m</canonical_units><grib></grib><amip></amip><description></description></entry>
   <entry id="humidity_mixing_ratio"><canonical_units>1</canonical_units><grib></grib><amip></amip><description></description></entry>
   <entry id="projection_x_coordinate"><canonical_units>m</canonical_units><grib></grib><amip></amip><description></description></entry>
   <entry id="projection_y_coordinate"><canonical_units>m</canonical_units><grib></grib><amip></amip><description></description></entry>
   <entry id="time"><canonical_units>s</canonical_units><grib></grib><amip></amip><description></description></entry>
</standard_name_table>
