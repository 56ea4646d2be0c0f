<?xml version="1.0"?>
<!-- The region list cfchecker asks for (its layout, one entry): cvr's files use no region names. -->
<standardized_region_list>
   <version_number>cvr-tests-excerpt</version_number>
   <date>2026-12-18</date>
   <entry id="global"></entry>
</standardized_region_list>
