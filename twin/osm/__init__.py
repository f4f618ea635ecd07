"""OpenStreetMap: real cities from an OSM extract.

Modules: ``extract`` (hostile input refused, the sanitised extract cropped to a box), ``network``
(the SUMO network through netconvert), ``buildings`` (footprints and heights in the network's
frame), ``importer`` (``twin import-osm``: an extract as a user scenario, scaled to its size; the
command line is ``twin.cli.osm``). See docs/OSM.md.
"""
