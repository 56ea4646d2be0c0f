<?xml version="1.0"?>
<!-- The area-type table cfchecker asks for (its layout, one entry): cvr's files use no area_type. -->
<area_type_table>
   <version_number>cvr-tests-excerpt</version_number>
   <date>2026-12-18</date>
   <entry id="land"></entry>
</area_type_table>
