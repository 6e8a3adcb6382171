"""The world: procedural rooms, rendering, the state graph, the search task and its rewards."""
