<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0" xmlns:bldg="http://www.opengis.net/citygml/building/2.0" xmlns:app="http://www.opengis.net/citygml/appearance/2.0" xmlns:gml="http://www.opengis.net/gml" gml:id="CM1">
  <gml:name>material test</gml:name>
  <gml:boundedBy><gml:Envelope srsName="EPSG:25832" srsDimension="3"><gml:lowerCorner>500000 5600000 100</gml:lowerCorner><gml:upperCorner>500100 5600100 120</gml:upperCorner></gml:Envelope></gml:boundedBy>
  <core:cityObjectMember>
    <bldg:Building gml:id="B1">
      <app:appearance><app:Appearance><app:theme>rgb</app:theme>
        <app:surfaceDataMember><app:X3DMaterial gml:id="MAT_RED"><app:diffuseColor>1 0 0</app:diffuseColor><app:transparency>0.25</app:transparency><app:target>#ROOF1</app:target></app:X3DMaterial></app:surfaceDataMember>
      </app:Appearance></app:appearance>
      <bldg:boundedBy><bldg:WallSurface gml:id="W1"><bldg:lod2MultiSurface><gml:MultiSurface>
        <gml:surfaceMember><gml:Polygon gml:id="WP1"><gml:exterior><gml:LinearRing><gml:posList>500010 5600010 100 500020 5600010 100 500020 5600010 110 500010 5600010 110 500010 5600010 100</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>
        <gml:surfaceMember><gml:Polygon gml:id="WP2"><gml:exterior><gml:LinearRing><gml:posList>500020 5600010 100 500020 5600020 100 500020 5600020 110 500020 5600010 110 500020 5600010 100</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>
      </gml:MultiSurface></bldg:lod2MultiSurface></bldg:WallSurface></bldg:boundedBy>
      <bldg:boundedBy><bldg:RoofSurface gml:id="R1"><bldg:lod2MultiSurface><gml:MultiSurface>
        <gml:surfaceMember><gml:Polygon gml:id="ROOF1"><gml:exterior><gml:LinearRing><gml:posList>500010 5600010 110 500020 5600010 110 500020 5600020 110 500010 5600020 110 500010 5600010 110</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>
      </gml:MultiSurface></bldg:lod2MultiSurface></bldg:RoofSurface></bldg:boundedBy>
    </bldg:Building>
  </core:cityObjectMember>
</core:CityModel>
